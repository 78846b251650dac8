"""One entry point for every kind of scene: `load_scene` and `list_scenes`."""

from __future__ import annotations

import difflib
import os
from pathlib import Path

from nsp_env.errors import excerpt
from nsp_env.paths import DATA_ENV_VAR, DataNotFoundError, data_root, find_data_root
from nsp_env.scenes.builtin import BUILTIN_SCENES, load_builtin_scene
from nsp_env.scenes.custom import load_custom_scene
from nsp_env.scenes.eth_ucy import (
    ETH_UCY_ALIASES,
    ETH_UCY_SCENES,
    list_eth_ucy_scenes,
    load_eth_ucy_scene,
)
from nsp_env.scenes.scene import DatasetNotFoundError, Scene, SceneError
from nsp_env.scenes.sdd import list_sdd_scenes, load_sdd_scene

_SDD_PREFIX = "sdd/"
_ETH_UCY_PREFIX = "eth_ucy/"
_YAML_SUFFIXES = (".yaml", ".yml")
#: Image files a user may pass by mistake instead of the scene YAML that describes them.
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".gif", ".webp")

_FORMS = (
    f"a built-in name ({', '.join(BUILTIN_SCENES)}), 'sdd/<video>' (e.g. 'sdd/coupa_0'), "
    "'eth_ucy/<scene>' (e.g. 'eth_ucy/zara2'), a path to a custom scene .yaml/.yml file, "
    "or a Scene"
)


def _image_path_error(text: str) -> SceneError:
    """A map image given where its scene YAML belongs: say so (and whether it exists)."""
    path = Path(text).expanduser()
    if path.is_file():
        sibling = [p.name for p in path.parent.glob("*.y*ml")][:3]
        hint = f" (e.g. {', '.join(sibling)} next to it)" if sibling else ""
        return SceneError(
            f"{text} is a map image; a PNG needs a scene YAML that gives its labels and scale "
            f"(docs/scenes.md): pass the .yaml file{hint}"
        )
    return SceneError(
        f"{text}: file not found; and a PNG needs a scene YAML that gives its labels and scale "
        "(docs/scenes.md): pass the path to that .yaml file"
    )


def load_scene(
    spec: str | os.PathLike | Scene,
    root: str | os.PathLike | None = None,
    max_map_pixels: int | None = None,
) -> Scene:
    """Resolve ``spec`` to a `Scene`.

    Args:
        spec: a built-in name (`BUILTIN_SCENES`), ``"sdd/<video>"``, ``"eth_ucy/<scene>"``, a path
            to a custom scene YAML file, or a `Scene` (returned as is).
        root: dataset folder for the ``sdd/`` and ``eth_ucy/`` forms (default: ``NSP_DATA``, then
            ``../shared/data``).
        max_map_pixels: bound on a custom scene's map, pixels (default ``NSP_MAX_MAP_PIXELS``,
            else 2**24; docs/scenes.md, "Limits").

    Raises:
        SceneError: unknown name or malformed scene; `DatasetNotFoundError` (a `SceneError`)
            when a dataset scene's files are missing.
    """
    if isinstance(spec, Scene):
        return spec
    if not isinstance(spec, (str, os.PathLike)):
        raise SceneError(f"cannot load a scene from {type(spec).__name__}; give {_FORMS}")
    text = os.fspath(spec)
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    if text.lower().endswith(_YAML_SUFFIXES):
        return load_custom_scene(text, max_map_pixels=max_map_pixels)
    if text.lower().endswith(_IMAGE_SUFFIXES):
        raise _image_path_error(text)
    if text in BUILTIN_SCENES:
        return load_builtin_scene(text)
    if text.startswith(_SDD_PREFIX):
        return load_sdd_scene(text[len(_SDD_PREFIX) :], root)
    if text.startswith(_ETH_UCY_PREFIX):
        return load_eth_ucy_scene(text[len(_ETH_UCY_PREFIX) :], root)

    hint = ""
    close = difflib.get_close_matches(text, BUILTIN_SCENES, n=1, cutoff=0.7)
    if close:
        hint = f" (did you mean {close[0]!r}?)"
    elif text in ETH_UCY_SCENES or text in ETH_UCY_ALIASES:
        hint = f" (did you mean 'eth_ucy/{text}'?)"
    elif "_" in text and text.rsplit("_", 1)[-1].isdigit():
        hint = f" (did you mean 'sdd/{text}'?)"
    raise SceneError(f"unknown scene {excerpt(text)}{hint}; give {_FORMS}")


def list_scenes(root: str | os.PathLike | None = None) -> list[str]:
    """Names `load_scene` accepts: the built-ins plus the dataset scenes found under ``root``.

    With ``root=None`` the datasets are looked up like `load_scene` does (``NSP_DATA``, then
    ``../shared/data``); when none is found only the built-ins are listed. An explicit ``root``
    that does not exist raises `DatasetNotFoundError`.
    """
    names = list(BUILTIN_SCENES)
    if root is None and find_data_root() is None:
        return names
    try:
        data_root(root)  # a wrong explicit root is an error, not an empty list
    except DataNotFoundError as exc:
        raise DatasetNotFoundError(f"{exc}; pass an existing root or set {DATA_ENV_VAR}") from exc
    for prefix, lister in ((_SDD_PREFIX, list_sdd_scenes), (_ETH_UCY_PREFIX, list_eth_ucy_scenes)):
        try:
            names += [prefix + n for n in lister(root)]
        except DatasetNotFoundError:
            continue  # that dataset is not installed; the other may be
    return names
