#!/usr/bin/env python
"""Fit a world model's gripper token on its frozen decoder tokens: the command line of :mod:`gaf.token_fit`
(``python -m gaf.token_fit`` is the same)."""

from __future__ import annotations

import sys

from gaf.token_fit import main

if __name__ == "__main__":
    main(sys.argv[1:])
