"""Shipping a trained model: packaging a run into the package and writing its card.

May import anything below it except bench-only code; nothing imports it.
"""
