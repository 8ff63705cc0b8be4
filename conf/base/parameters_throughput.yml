# Table 12 (inference speed) of the trained `train` models: data/08_reporting/throughput/table12.{csv,md}
# (also artifacts of the parent run, throughput/). Every backend times the same weights on the set's test boxes.
throughput:
  # Which train checkpoints: one value or a list per run axis (null: not filtered); one run per architecture.
  where: {set: Set01, mode: both_dev, arch: [XS, S, M, L, XL], transform: true, seed: 0, loss: mse,
          batch_norm: false, dropout: 0.0}
  # torch_eager | torch_compile | onnxruntime | onnxruntime_chunked (CPU) | cuda_eager | cuda_compile (skipped,
  # with a log line, without a GPU)
  backends: [torch_eager, torch_compile, onnxruntime, onnxruntime_chunked, cuda_eager, cuda_compile]
  batch_sizes: [1, 16, 256, 4096, 65536]
  threads: [1, 2]       # intra-op threads of torch and ONNX Runtime; each is a column of the table
  warmup: 10            # untimed calls before each measurement (the paper: 10)
  iterations: 100       # timed calls; a cell is their median, with the quartiles (the paper: mean of 100)
  rounds: 1             # the backends take turns this many times per cell (iterations each)
  compile:              # torch.compile(mode=...), with Inductor settings (torch._inductor.config) while it compiles
    mode: null
    options: {freezing: true}   # constant-fold the weights into the graph (inference only)
    dynamic: false      # one graph per batch size
  onnx:
    opset: 17
    optimization: all   # disable | basic | extended | all (ONNX Runtime graph optimisation level)
    spinning: false     # idle intra-op threads spin (fast alone, slow beside another busy process)
    chunk: 4096         # onnxruntime_chunked: rows per run, so the hidden activations stay in the core's cache
    atol: 1.0e-5        # largest |ONNX Runtime - PyTorch| output allowed on the test boxes
  serve:                # the served MLflow pyfunc model: `mlflow models serve` on 127.0.0.1, a free port
    enabled: true
    requests: 200       # timed requests per size (after `warmup` untimed ones); p50 and p99 latency
    sizes: [1, 1000]    # boxes per request
    threads: 1          # OMP_NUM_THREADS of the server
    startup_timeout_s: 180
