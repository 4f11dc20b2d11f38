"""Streaming estimation: filters, board twist from pose, wrench at the board centre, interaction forces."""
