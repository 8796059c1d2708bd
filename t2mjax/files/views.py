"""The views a rendered clip can be drawn in; no imports, so the command line can offer them without numpy."""

VIEWS = ("top", "side")
DEFAULT_VIEW = "side"  # a camera following the body (files/camera.py); "top": the ground plane from above
