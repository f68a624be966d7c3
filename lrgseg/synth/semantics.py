"""Semantic class codes of the synthetic scenes (one table for all scene kinds).

======  ==============  ===========================================================
code    name            used in
======  ==============  ===========================================================
0       floor           room, tabletop (the floor beyond the table)
1       ceiling         room
2       wall            room, tabletop (a wall behind the table)
3       beam            room
4       column          room
5       window          room
6       door            room
7       table           room, tabletop (the supporting table)
8       chair           room
9       sofa            room
10      bookcase        room (shelves with their books)
11      board           room (white/black boards on walls)
12      clutter         room (boxes, bins, monitors, ...)
13      box             tabletop
14      cylinder        tabletop (cans, bottles, standing or lying)
15      sphere          tabletop (balls)
16      bowl            tabletop (open hemispherical shells)
20      ground          outdoor (the terrain)
21      building        outdoor (walls and roof)
22      tree            outdoor (trunk and crown)
23      car             outdoor
24      pole            outdoor (street lights, signs)
25      fence           outdoor
26      low_vegetation  outdoor (bushes, hedges)
======  ==============  ===========================================================

Codes 0-12 follow the S3DIS class order so room labels can be compared with S3DIS directly.
"""

import numpy as np

FLOOR, CEILING, WALL, BEAM, COLUMN, WINDOW, DOOR, TABLE, CHAIR, SOFA, BOOKCASE, BOARD, CLUTTER = range(13)
BOX, CYLINDER, SPHERE, BOWL = 13, 14, 15, 16
GROUND, BUILDING, TREE, CAR, POLE, FENCE, LOW_VEGETATION = range(20, 27)

SEMANTIC_CLASSES: dict[int, str] = {
    FLOOR: "floor",
    CEILING: "ceiling",
    WALL: "wall",
    BEAM: "beam",
    COLUMN: "column",
    WINDOW: "window",
    DOOR: "door",
    TABLE: "table",
    CHAIR: "chair",
    SOFA: "sofa",
    BOOKCASE: "bookcase",
    BOARD: "board",
    CLUTTER: "clutter",
    BOX: "box",
    CYLINDER: "cylinder",
    SPHERE: "sphere",
    BOWL: "bowl",
    GROUND: "ground",
    BUILDING: "building",
    TREE: "tree",
    CAR: "car",
    POLE: "pole",
    FENCE: "fence",
    LOW_VEGETATION: "low_vegetation",
}

#: the ASPRS LAS class of each outdoor class (LAS 1.4 table 17); the others are 1, "unclassified"
ASPRS_CLASSES: dict[int, int] = {GROUND: 2, LOW_VEGETATION: 3, TREE: 5, BUILDING: 6}


def asprs_classification(semantic: np.ndarray) -> np.ndarray:
    """The ASPRS classification (uint8) of outdoor points with these semantic codes: what a LiDAR
    provider's classification of the same scene would say, so that a generated tile written as LAS
    is classified like a delivered one (its ground class 2 becomes one instance by default)."""
    lookup = np.ones(max(SEMANTIC_CLASSES) + 1, np.uint8)
    for code, asprs in ASPRS_CLASSES.items():
        lookup[code] = asprs
    return lookup[np.asarray(semantic)]
