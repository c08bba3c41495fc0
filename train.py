#!/usr/bin/env python
"""Thin entry point: the same program as the installed ``hebbvision-train``."""

import sys

from hebbvision.programs.cli import train_main

if __name__ == "__main__":
    sys.exit(train_main())
