"""Collision boxes read from SDFormat text, checked against the models' own numbers."""

import math

import numpy as np
import pytest

from lbdrake.analysis.model_boxes import BodyExtent, model_boxes, read_boxes
from lbdrake.worlds.junction import JunctionConfig, generate


def _key(boxes):
    return sorted(
        (b.name, np.round(b.centre, 9).tolist(), np.round(b.half, 9).tolist(), round(b.yaw, 9)) for b in boxes
    )


def test_the_generated_seed003_junction_has_the_hand_written_worlds_walls():
    # lbdrake/worlds/junction.py: the defaults reproduce models/blind_corner.sdf.
    assert _key(read_boxes(generate(JunctionConfig()).sdf)) == _key(model_boxes("package://lbdrake/blind_corner.sdf"))


def test_a_parked_car_turned_90_degrees_spans_its_length_along_y():
    # models/parked_car.sdf's lower body: 4.4 x 1.8 m about the body origin; at [0.95, 3.3, 90].
    boxes = [
        b
        for b in read_boxes(generate(JunctionConfig(parked_cars=[[0.95, 3.3, 90.0]])).sdf)
        if b.name.startswith("parked_car_0/lower_body")
    ]
    (lower,) = boxes
    xy = lower.corners_xy()
    assert xy.min(axis=0) == pytest.approx([0.95 - 0.9, 3.3 - 2.2])
    assert xy.max(axis=0) == pytest.approx([0.95 + 0.9, 3.3 + 2.2])
    # The same car placed as a static object.
    placed = [b.placed(0.95, 3.3, math.radians(90.0)) for b in model_boxes("package://lbdrake/parked_car.sdf")]
    assert placed[0].corners_xy().min(axis=0) == pytest.approx(xy.min(axis=0))


def test_a_rolled_cylinder_becomes_its_bounding_box_and_meshes_are_refused():
    sdf = """<sdf version="1.9"><model name="m"><link name="body"><pose>1 2 0 0 0 0</pose>
      <collision name="wheel"><pose>0 0 0.3 1.5707963267948966 0 0</pose>
        <geometry><cylinder><radius>0.3</radius><length>0.2</length></cylinder></geometry></collision>
      </link></model></sdf>"""
    (wheel,) = read_boxes(sdf)
    assert wheel.centre == pytest.approx((1.0, 2.0, 0.3))
    assert wheel.half == pytest.approx((0.3, 0.1, 0.3))  # its axis along y after the roll
    extent = BodyExtent.of([wheel])
    assert (extent.bottom_m, extent.top_m) == pytest.approx((0.0, 0.6))
    with pytest.raises(ValueError, match="mesh"):
        read_boxes(
            sdf.replace(
                "<cylinder><radius>0.3</radius><length>0.2</length></cylinder>", "<mesh><uri>x.obj</uri></mesh>"
            )
        )
