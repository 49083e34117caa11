"""Writes the SDFormat worlds that are easier to generate than to type: the blind corner, the
underground car park and seed 000's annular corridor (three variants). Run from the repository
root:

    .venv/bin/python scripts/generate_worlds.py

The generated .sdf files are committed; this script documents how they were made. Surfaces
carry the grey textures of models/textures (see generate_textures.py) so that stereo matching
finds detail; the ground is made of 6 m textured tiles."""

from pathlib import Path

MODELS = Path(__file__).resolve().parents[1] / "lbdrake" / "models"
CONCRETE, PILLAR, CAR_COLOURS = (
    "0.7 0.7 0.68 1.0",
    "0.6 0.6 0.62 1.0",
    ["0.1 0.25 0.8 1.0", "0.75 0.1 0.1 1.0", "0.85 0.85 0.85 1.0", "0.15 0.15 0.15 1.0"],
)
WALL = "0.75 0.72 0.65 1.0"


def box(name, c, size, colour=CONCRETE, collision=True, texture="concrete"):
    col = (
        f'<collision name="collision"><geometry><box><size>{size[0]} {size[1]} {size[2]}</size></box></geometry></collision>'
        if collision
        else ""
    )
    tex = f"<drake:diffuse_map>package://lbdrake/textures/{texture}.png</drake:diffuse_map>" if texture else ""
    return (
        f'    <link name="{name}"><pose>{c[0]} {c[1]} {c[2]} 0 0 {c[3] if len(c) > 3 else 0}</pose>{col}\n'
        f'      <visual name="visual"><geometry><box><size>{size[0]} {size[1]} {size[2]}</size></box></geometry>'
        f"<material><diffuse>{colour}</diffuse>{tex}</material></visual></link>\n"
    )


def ground(half, tile=6.0):
    links, k = [], 0
    n = int(round(2 * half / tile))
    for i in range(n):
        for j in range(n):
            x, y = -half + tile * (i + 0.5), -half + tile * (j + 0.5)
            links.append(
                box(
                    f"ground_{k}",
                    (x, y, -0.05),
                    (tile, tile, 0.1),
                    "0.45 0.45 0.47 1.0",
                    collision=False,
                    texture="asphalt",
                )
            )
            k += 1
    return links


def world(name, comment, links, half=48.0, centre=(0.0, 0.0)):
    g = [line.replace("<pose>", "<pose>", 1) for line in ground(half)]
    if centre != (0.0, 0.0):
        shifted = []
        for line in g:
            head, rest = line.split("<pose>", 1)
            xyz, tail = rest.split("</pose>", 1)
            v = [float(t) for t in xyz.split()]
            v[0] += centre[0]
            v[1] += centre[1]
            shifted.append(f"{head}<pose>{' '.join(f'{t:g}' for t in v)}</pose>{tail}")
        g = shifted
    return (
        f'<?xml version="1.0"?>\n<!-- {comment} -->\n<sdf version="1.9">\n  <model name="{name}">\n'
        f"    <static>true</static>\n" + "".join(g) + "".join(links) + "  </model>\n</sdf>\n"
    )


def blind_corner():
    L = [
        box("inside_corner_wall_along_rover_road", (-7.5, 0.9, 1.0), (15.0, 0.3, 2.0), WALL),
        box("inside_corner_wall_along_cross_road", (-0.15, 8.0, 1.0), (0.3, 14.2, 2.0), WALL),
        box("outside_wall_along_rover_road", (-7.5, -5.4, 1.0), (15.0, 0.3, 2.0), WALL),
        box("outside_wall_along_cross_road", (-0.15, -10.25, 1.0), (0.3, 9.7, 2.0), WALL),
        box("far_wall", (6.15, 0.0, 1.0), (0.3, 30.0, 2.0), WALL),
    ]
    L.append(
        '    <link name="camera_pole">\n      <pose>5.6 -4.8 1.25 0 0 0</pose>\n'
        '      <collision name="collision"><geometry><cylinder><radius>0.05</radius><length>2.5</length></cylinder></geometry></collision>\n'
        '      <visual name="visual"><geometry><cylinder><radius>0.05</radius><length>2.5</length></cylinder></geometry>\n'
        "        <material><diffuse>0.2 0.2 0.2 1.0</diffuse></material></visual>\n    </link>\n"
    )
    grid = ['    <link name="calibration_grid">\n']
    for i in range(7):
        for nm, c, sz in (
            (f"grid_line_x_{i}", (0.5 * i, 0.0, 0.001), (0.02, 3.0, 0.002)),
            (f"grid_line_y_{i}", (1.5, -1.5 + 0.5 * i, 0.001), (3.0, 0.02, 0.002)),
        ):
            grid.append(
                f'      <visual name="{nm}"><pose>{c[0]} {c[1]} {c[2]} 0 0 0</pose>\n'
                f"        <geometry><box><size>{sz[0]} {sz[1]} {sz[2]}</size></box></geometry>\n"
                f"        <material><diffuse>0.95 0.95 0.95 1.0</diffuse></material></visual>\n"
            )
    grid.append("    </link>\n")
    L.append("".join(grid))
    comment = (
        "Blind-corner junction after seed 003 §2.2 and §3.2 (figures 3, 4, 17).\n"
        "     World frame: origin where the rover's path (y = 0, driving +x) meets the blind-corner line\n"
        "     x = 0; z up.  Two 6 m wide roads meet at a right angle: the rover's road spans\n"
        "     y in [-5.25, 0.75] for x < 0, the cross road spans x in [0, 6].  Solid walls on the inside\n"
        "     corner (x < 0, y > 0.75) hide the cross road's left arm from the approaching rover; a static\n"
        "     wall closes the far side of the junction (x = 6), the one the onboard-only rover stops for.\n"
        "     A pole at the outer corner carries the infrastructure camera at 2.5 m, looking over the\n"
        "     3 x 3 m calibration grid (7 x 7 points) at x in [0, 3], y in [-1.5, 1.5]."
    )
    return world("blind_corner", comment, L, half=18.0)


def parking_garage():
    L = []
    # Interior x in [0, 40], y in [-12, 12], 3 m high, ceiling slab; entrance gap |y| < 4 at x = 0.
    L.append(box("wall_back", (40.15, 0, 1.5), (0.3, 24.6, 3.0)))
    L.append(box("wall_left", (20, 12.15, 1.5), (40.6, 0.3, 3.0)))
    L.append(box("wall_right", (20, -12.15, 1.5), (40.6, 0.3, 3.0)))
    L.append(box("wall_front_left", (-0.15, 8.0, 1.5), (0.3, 8.0, 3.0)))
    L.append(box("wall_front_right", (-0.15, -8.0, 1.5), (0.3, 8.0, 3.0)))
    L.append(box("ceiling", (20, 0, 3.15), (40.6, 24.6, 0.3)))
    L.append(box("entrance_lintel", (-0.15, 0, 2.75), (0.3, 8.0, 0.5)))
    k = 0
    for x in (8, 16, 24, 32):
        for y in (-6.5, 6.5):
            L.append(box(f"pillar_{k}", (x, y, 1.5), (0.6, 0.6, 3.0), PILLAR))
            k += 1
    # Parked cars nose-in along both walls, between the pillars (some bays empty).
    k = 0
    for i, x in enumerate([3.5, 5.9, 10.5, 12.9, 18.5, 20.9, 26.5, 28.9, 34.5, 36.9]):
        for side, y in ((0, 9.6), (1, -9.6)):
            if (i + side) % 4 == 3:
                continue
            L.append(box(f"car_{k}_body", (x, y, 0.55, 1.5708), (4.4, 1.8, 0.8), CAR_COLOURS[k % 4], texture="speckle"))
            L.append(
                box(
                    f"car_{k}_cabin",
                    (x, y - 0.2 if y > 0 else y + 0.2, 1.2, 1.5708),
                    (2.4, 1.6, 0.55),
                    CAR_COLOURS[k % 4],
                    texture="speckle",
                )
            )
            k += 1
    # Hanging signs over the aisle.
    for i, x in enumerate((6, 14, 22, 30)):
        L.append(box(f"sign_{i}", (x, 0.0, 2.6), (0.05, 1.2, 0.4), "0.1 0.6 0.2 1.0", texture="speckle"))
    # Outside: two buildings flanking the approach.
    L.append(box("building_north", (-15, 11, 3.0), (20, 6, 6.0), "0.8 0.75 0.65 1.0"))
    L.append(box("building_south", (-15, -11, 3.0), (20, 6, 6.0), "0.8 0.75 0.65 1.0"))
    L.append(box("kiosk", (-8, -5, 1.2), (2.0, 1.5, 2.4), "0.5 0.3 0.2 1.0"))
    return world(
        "parking_garage",
        "Underground car park (seeds 000, 002): interior x 0..40, y -12..12 m, 3 m high with a "
        "ceiling, pillars every 8 m, parked cars in bays, hanging signs; the entrance is the gap "
        "|y| < 4 m in the wall at x = 0, approached from outside between two buildings.",
        L,
        half=36.0,
        centre=(6.0, 0.0),
    )


def corridor(variant):
    # Seed 000 §4.1: a closed rectangular annular corridor. Outer 30 x 20 m, 3 m wide corridor.
    L = []
    ox, oy, w, h = 15.0, 10.0, 3.0, 2.5
    gap = variant == "missing"
    # Outer walls (the south wall is missing over x in [4, 22] in the 'missing' variant).
    L.append(box("outer_north", (0, oy + 0.15, h / 2), (2 * ox + 0.6, 0.3, h)))
    if gap:
        L.append(box("outer_south_a", (-ox + 2.0, -oy - 0.15, h / 2), (4.6, 0.3, h)))
        L.append(box("outer_south_b", (ox - 4.0 + 0.15, -oy - 0.15, h / 2), (8.3, 0.3, h)))
    else:
        L.append(box("outer_south", (0, -oy - 0.15, h / 2), (2 * ox + 0.6, 0.3, h)))
    L.append(box("outer_east", (ox + 0.15, 0, h / 2), (0.3, 2 * oy, h)))
    L.append(box("outer_west", (-ox - 0.15, 0, h / 2), (0.3, 2 * oy, h)))
    # Inner block, hollow: its south face also missing over the same stretch in 'missing'.
    ix, iy = ox - w, oy - w
    L.append(box("inner_north", (0, iy - 0.15, h / 2), (2 * ix, 0.3, h)))
    if gap:
        L.append(box("inner_south_a", (-ix + 1.0, -iy + 0.15, h / 2), (2.0, 0.3, h)))
        L.append(box("inner_south_b", (ix - 2.5, -iy + 0.15, h / 2), (5.0, 0.3, h)))
    else:
        L.append(box("inner_south", (0, -iy + 0.15, h / 2), (2 * ix, 0.3, h)))
    L.append(box("inner_east", (ix - 0.15, 0, h / 2), (0.3, 2 * iy, h)))
    L.append(box("inner_west", (-ix + 0.15, 0, h / 2), (0.3, 2 * iy, h)))
    # Three cubic obstacles (1 m), against the outer walls so the corridor stays passable.
    for i, (x, y) in enumerate([(-6.0, oy - 0.5), (ox - 0.5, 2.0), (-ox + 0.5, -3.0)]):
        L.append(box(f"cube_{i}", (x, y, 0.5), (1.0, 1.0, 1.0), "0.9 0.5 0.1 1.0", texture="speckle"))
    if variant == "rich":
        # Line and surface features: pilasters every 2.5 m on the outer walls, niches and posts.
        k = 0
        for x in [-12.5 + 2.5 * i for i in range(11)]:
            for y in (oy - 0.15, -oy + 0.15):
                L.append(box(f"pilaster_{k}", (x, y, h / 2), (0.3, 0.3, h), "0.55 0.55 0.6 1.0"))
                k += 1
        for y in [-7.5 + 2.5 * i for i in range(7)]:
            for x in (ox - 0.15, -ox + 0.15):
                L.append(box(f"pilaster_{k}", (x, y, h / 2), (0.3, 0.3, h), "0.55 0.55 0.6 1.0"))
                k += 1
        for i, x in enumerate((-9.0, -3.0, 3.0, 9.0)):
            L.append(box(f"beam_{i}", (x, 0.0, h - 0.2), (0.3, 2 * oy, 0.3), "0.5 0.5 0.5 1.0"))
    name = f"corridor_{variant}"
    comment = {
        "rich": "rich features: pilasters, beams",
        "sparse": "sparse features: plain walls",
        "missing": "line and surface features missing: both walls absent on x -10..7 of the south leg",
    }[variant]
    return world(
        name, f"Seed 000 §4.1 annular corridor (outer 30 x 20 m, 3 m wide, three 1 m cubes), {comment}.", L, half=18.0
    )


if __name__ == "__main__":
    (MODELS / "blind_corner.sdf").write_text(blind_corner())
    (MODELS / "parking_garage.sdf").write_text(parking_garage())
    for v in ("rich", "sparse", "missing"):
        (MODELS / f"corridor_{v}.sdf").write_text(corridor(v))
    print("wrote blind_corner.sdf, parking_garage.sdf, corridor_{rich,sparse,missing}.sdf")
