"""Worlds as data: junction configs that generate their SDFormat worlds (``junction.py``), the
links they are made of (``sdf_links.py``) and the pole camera's calibration grid they draw
(``calibration_grid.py``)."""
