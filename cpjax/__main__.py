"""``python -m cpjax VERB ...`` is the ``cpjax`` command."""

from cpjax.cli import main

main()
