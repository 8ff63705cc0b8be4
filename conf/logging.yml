# Kedro's logging for this project (Kedro reads conf/logging.yml; KEDRO_LOGGING_CONFIG names another file).
# On a terminal the rich handler, as Kedro's default; when stdout is a pipe or a file, a plain one that keeps each
# record on one line (rich would wrap it at about 50 characters). overproj_pipeline.framework.log_output picks one.
version: 1

disable_existing_loggers: False

formatters:
  plain:
    format: "[%(asctime)s] %(levelname)-8s %(message)s (%(name)s)"
    datefmt: "%m/%d/%y %H:%M:%S"

handlers:
  rich:
    class: kedro.logging.RichHandler
    rich_tracebacks: True
    level: ext://overproj_pipeline.framework.log_output.RICH_LEVEL
  plain:
    class: logging.StreamHandler
    stream: ext://sys.stdout
    formatter: plain
    level: ext://overproj_pipeline.framework.log_output.PLAIN_LEVEL

loggers:
  kedro:
    level: INFO

root:
  handlers: [rich, plain]
