"""``python -m apac.config``: rewrite ``docs/config.md`` from the schema."""

from .docs import main

main()
