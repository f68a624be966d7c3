"""lrgseg: class-agnostic instance segmentation of point clouds by learned region growing."""

__version__ = "0.1.0"
