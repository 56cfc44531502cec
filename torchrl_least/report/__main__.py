"""``python -m torchrl_least.report RUNS_DIR --out DIR``."""

from torchrl_least.report import main

raise SystemExit(main())
