"""PourIt! model side: training, evaluation, export and reference tools."""

__version__ = "0.1.0"
