"""The shipped suites (``*.toml``), installed as package data of ``lanebench.suites``."""
