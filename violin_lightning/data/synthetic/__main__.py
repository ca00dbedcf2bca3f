"""``python -m violin_lightning.data.synthetic``: the ``violin-synth`` command."""

import sys

from violin_lightning.data.synthetic.dataset import main

sys.exit(main())
