"""Bounds on what a user's scene files may ask the loader to build (docs/scenes.md, "Limits").

A scene YAML is a few hundred bytes and a label map a few megapixels (the largest SDD mask is
2019 x 1417 = 2.9 MP). The bounds below are far above that and far below what exhausts a
machine: every per-pixel array of the env costs about 24 bytes a pixel, so the default map
bound of 2**24 px (4096 x 4096, 164 m square at 0.04 m/px) keeps a scene under ~0.4 GB. They are
checked before the work they bound: the file size before reading, the YAML node count before
building Python objects (an alias bomb of 353 bytes expands to 9**9 items), the image size
from its header before decoding.
"""

from __future__ import annotations

import io
import os
import warnings

import yaml

from nsp_env.scenes.scene import SceneError

#: Largest scene YAML file, bytes.
MAX_SCENE_YAML_BYTES = 1 << 20
#: Most YAML nodes a scene file may expand to (aliases counted at every use).
MAX_SCENE_YAML_NODES = 100_000
#: Deepest nesting of YAML collections in a scene file.
MAX_SCENE_YAML_DEPTH = 16
#: Default bound on a map or background image, pixels (width x height).
DEFAULT_MAX_MAP_PIXELS = 1 << 24
#: Environment variable that raises (or lowers) `DEFAULT_MAX_MAP_PIXELS`.
MAX_MAP_PIXELS_ENV_VAR = "NSP_MAX_MAP_PIXELS"


class LimitError(SceneError):
    """A scene file exceeds a bound of `nsp_env.scenes.limits` (the loader re-raises it as a
    `SceneError` that names the file)."""


def max_map_pixels(override: int | None = None) -> int:
    """The map-size bound: ``override``, else ``NSP_MAX_MAP_PIXELS``, else the default."""
    if override is not None:
        value, where = override, "max_map_pixels"
    elif os.environ.get(MAX_MAP_PIXELS_ENV_VAR):
        text = os.environ[MAX_MAP_PIXELS_ENV_VAR]
        where = f"{MAX_MAP_PIXELS_ENV_VAR}={text[:40]!r}"
        try:
            value = int(text)
        except ValueError:
            raise LimitError(
                f"{where} is not an integer; give a pixel count, e.g. 50000000"
            ) from None
    else:
        return DEFAULT_MAX_MAP_PIXELS
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise LimitError(f"{where} must be a positive integer (pixels), got {str(value)[:40]}")
    return value


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def image_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` of an encoded image from its header alone, or None if unreadable.

    A PNG's size is bytes 16-24 (the IHDR chunk); other formats are read by Pillow, which
    parses headers lazily."""
    if data.startswith(_PNG_SIGNATURE) and len(data) >= 24 and data[12:16] == b"IHDR":
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    from PIL import Image  # a dependency of matplotlib and imageio

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as image:
                return image.size
    except Image.DecompressionBombError as exc:  # above Pillow's own bound: parse its message
        numbers = [int(t) for t in str(exc).replace("(", " ").split() if t.isdigit()]
        return (numbers[0], 1) if numbers else (1 << 62, 1)
    except Exception:  # not an image Pillow knows: cv2 decides (and refuses) later
        return None


def check_image_size(data: bytes, limit: int) -> None:
    """Raise `LimitError` if the encoded image has more than ``limit`` pixels."""
    size = image_size(data)
    if size is not None and size[0] * size[1] > limit:
        raise LimitError(
            f"is {size[0]} x {size[1]} = {size[0] * size[1]:,} px, above the {limit:,} px bound "
            f"(docs/scenes.md, 'Limits'); shrink the map (a coarser metres_per_pixel) or raise "
            f"the bound with {MAX_MAP_PIXELS_ENV_VAR} or load_scene(..., max_map_pixels=...)"
        )


def _count_nodes(root: yaml.Node) -> int:
    """Nodes of the document with every alias expanded, refusing too many or too deep."""
    memo: dict[int, int] = {}

    def count(node: yaml.Node, depth: int) -> int:
        if depth > MAX_SCENE_YAML_DEPTH:
            raise LimitError(
                f"nests deeper than {MAX_SCENE_YAML_DEPTH} levels (or an alias refers to "
                "itself); a scene file is a flat mapping"
            )
        key = id(node)
        if key in memo:  # an alias: the same node again, costing its size again
            return memo[key]
        total = 1
        if isinstance(node, yaml.SequenceNode):
            children = node.value
        elif isinstance(node, yaml.MappingNode):
            children = [item for pair in node.value for item in pair]
        else:
            children = []
        for child in children:
            total += count(child, depth + 1)
            if total > MAX_SCENE_YAML_NODES:
                raise LimitError(
                    f"expands to more than {MAX_SCENE_YAML_NODES:,} YAML nodes (aliases count "
                    "at every use); a scene file needs a few hundred: remove the aliases"
                )
        memo[key] = total
        return total

    return count(root, 0)


def bounded_safe_load(text: str):
    """``yaml.safe_load`` that refuses, before building anything, a document over the bounds."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _count_nodes(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()
