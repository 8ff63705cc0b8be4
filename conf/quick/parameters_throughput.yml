# Light profile (`--env quick`): fewer timed calls, one thread count, 50 requests per size.
throughput:
  warmup: 3
  iterations: 20
  threads: [1]
  serve: {requests: 50}
