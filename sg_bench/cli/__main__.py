"""``python -m sg_bench.cli``: the same as the ``sg-bench`` command."""

from sg_bench.cli import main

raise SystemExit(main())
