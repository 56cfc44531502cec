# The recipes' logging: Hydra's default format, to the console only. The run writes its own
# <log_dir>/run.log once it starts (torchrl_least.training.loggers.open_run_log), so a start that
# stops at a config error or a resume mismatch writes no file.
version: 1
formatters:
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stdout
root:
  level: INFO
  handlers: [console]

disable_existing_loggers: false
