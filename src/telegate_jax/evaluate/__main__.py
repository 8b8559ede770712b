"""`python -m telegate_jax.evaluate`: see `telegate_jax.evaluate.cli`."""

import sys

from telegate_jax.evaluate.cli import main

sys.exit(main())
