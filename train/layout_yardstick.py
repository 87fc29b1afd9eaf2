"""Retired: a layout's case-known ceiling is V_case of `python -m train.yardstick --layout`."""

from train.moved import moved

moved(__name__, "python -m train.layout_yardstick",
      "python -m train.yardstick --layout NAME [--width W] [--movers all] (V_case: the case "
      "known)")
