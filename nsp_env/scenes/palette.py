"""Render colours of custom-scene labels that give none: by what the label's name says it is
(roads unlike walkways, trees unlike buildings), else by terrain, shaded per label so that two
labels of one terrain still differ on screen."""

from __future__ import annotations

from nsp_env.scenes.scene import Terrain

RGB = tuple[int, int, int]

#: Colour by a word of the label's name (lower case; the first matching entry wins). The SDD
#: labels' colours where SDD has the class.
NAMED_COLOURS: tuple[tuple[tuple[str, ...], RGB], ...] = (
    (("road", "street", "lane", "car", "parking", "asphalt", "drive"), (128, 128, 136)),
    (("tree", "bush", "hedge", "shrub", "vegetation", "forest"), (38, 96, 46)),
    (("grass", "lawn", "park", "garden", "field", "turf"), (128, 182, 92)),
    (("water", "fountain", "pond", "pool", "river", "lake"), (80, 140, 200)),
    (("building", "structure", "house", "wall", "roof", "shop", "store"), (150, 84, 64)),
    (("pillar", "column", "pole", "bench", "furniture", "fence", "bin"), (110, 90, 120)),
    (("walkway", "sidewalk", "pavement", "path", "floor", "plaza", "square", "ground"),
     (212, 204, 188)),
    (("crossing", "crosswalk", "zebra"), (236, 236, 226)),
    (("sand", "gravel", "dirt"), (214, 190, 140)),
)  # fmt: skip

#: Colour of a label whose name says nothing known, by terrain (the SDD palette).
TERRAIN_COLOURS: dict[Terrain, RGB] = {
    Terrain.FREE: (212, 204, 188),
    Terrain.OBSTACLE: (150, 84, 64),
    Terrain.WEAK: (128, 182, 92),
}
#: Brightness factors for the 1st, 2nd, ... unnamed label of the same terrain.
_SHADES = (1.0, 0.78, 1.18, 0.62, 1.32, 0.9, 1.1)


def named_colour(name: str) -> RGB | None:
    """The colour a label's name implies ("service road" -> road grey), or None."""
    words = name.lower().replace("-", " ").replace("_", " ").split()
    for keys, colour in NAMED_COLOURS:
        if any(w.startswith(k) for w in words for k in keys):
            return colour
    return None


def default_label_colours(labels: dict[int, tuple[str, Terrain]]) -> dict[int, RGB]:
    """Colour per label value for labels ``{value: (name, terrain)}`` that give none: by name,
    else the first shade of the terrain's colour that no other of these labels has."""
    out = {v: c for v, (name, _) in labels.items() if (c := named_colour(name)) is not None}
    used = set(out.values())
    for value in sorted(set(labels) - set(out)):
        base = TERRAIN_COLOURS[labels[value][1]]
        shades = [tuple(min(255, round(c * f)) for c in base) for f in _SHADES]
        colour = next((c for c in shades if c not in used), shades[0])
        out[value] = colour  # type: ignore[assignment]
        used.add(colour)
    return out
