#!/usr/bin/env python
"""Thin entry point: the same program as the installed ``hebbvision-eval``."""

import sys

from hebbvision.programs.cli import eval_main

if __name__ == "__main__":
    sys.exit(eval_main())
