"""``python -m bench.driver``."""

from bench.driver.cli import main

main()
