"""The programs: train, evaluate, compare, view, contrast report and results table, each a module with a
typed options dataclass and a ``main``; ``cli.py`` holds the console entry points. The only code that
creates run directories."""
