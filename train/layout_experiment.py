"""Retired: the layouts' sweep is `python -m train.reproduce --layout A B ...`."""

from train.moved import moved

moved(__name__, "python -m train.layout_experiment",
      "python -m train.reproduce --layout paper two_by_two one_by_three dense (each layout "
      "into --out/NAME, then summary.md across them)")
