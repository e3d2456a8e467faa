"""``python -m kdfvote.cli ...`` (and ``torchrun ... -m kdfvote.cli train ...``): ``kdfvote``."""

from kdfvote.cli.main import main

raise SystemExit(main())
