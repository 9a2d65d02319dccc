"""Turning recorded runs into numbers: the accuracy metric of design.md section 5."""
