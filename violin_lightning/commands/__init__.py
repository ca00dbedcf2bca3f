"""Every console script and ``python -m`` entry point, apart from the library.

Each command composes a config (or parses its flags), checks it with :mod:`violin_lightning.validate` (library
code, which :func:`~violin_lightning.generation.generate` and :func:`~violin_lightning.evaluation.evaluate`
call too), and calls one library function. Nothing outside this package imports it.
"""

from violin_lightning import threads

threads.configure()  # before any command imports torch: OpenMP reads its wait policy once, as it loads
