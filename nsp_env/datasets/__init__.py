"""Real pedestrian datasets as batched 20-frame windows with packed neighbours.

* `WindowBatch` (`windows`): the container; `finite_difference_velocity`, `translate_to_origin`.
* `load_nsp_split` (`nsp_pickle`): the NSP paper's SDD windows with recovered windows and
  neighbours, Y-net goals on test.
* `load_sdd_trajnet` (`trajnet`), `load_sdd_raw` (`sdd_raw`): SDD from the TrajNet split or the
  raw annotations.
* `load_sgan`, `sgan_to_pixels`, `load_homography` (`sgan`): ETH/UCY leave-one-out folds.
* `sdd_nsp_splits`, `sgan_splits` (`splits`): train / val / test.

All loaders raise `DatasetError` (a ``ValueError``) for missing or malformed input, naming the
file, the line and the fix. Data is read from the data root (`nsp_env.paths.data_root`).
"""

from nsp_env.datasets.errors import DatasetError, DatasetMissingError
from nsp_env.datasets.neighbours import (
    AgentTable,
    TableWindows,
    WindowMatch,
    build_neighbours,
    match_windows,
    windows_from_table,
)
from nsp_env.datasets.nsp_pickle import (
    cache_dir,
    check_goal_alignment,
    load_nsp_split,
    read_nsp_pickle,
    read_ynet_goals,
    recover_video,
    sdd_table,
)
from nsp_env.datasets.sdd_raw import (
    load_raw_table,
    load_sdd_raw,
    raw_videos,
    raw_windows,
    read_raw_file,
)
from nsp_env.datasets.sgan import (
    SGAN_FOLDS,
    Homography,
    load_homography,
    load_sgan,
    read_sgan_file,
    sgan_scene,
    sgan_to_pixels,
    sgan_windows,
)
from nsp_env.datasets.splits import SDD_VAL_VIDEOS, sdd_nsp_splits, sgan_splits, split_by_videos
from nsp_env.datasets.trajnet import (
    load_sdd_trajnet,
    load_trajnet_table,
    read_sdd_ratios,
    read_trajnet_file,
    trajnet_videos,
    trajnet_windows,
)
from nsp_env.datasets.windows import (
    DT,
    OBS_LEN,
    PRED_LEN,
    SDD_CLASSES,
    WINDOW_LEN,
    TranslatedWindows,
    WindowBatch,
    finite_difference_velocity,
    translate_to_origin,
)

__all__ = [
    "DT",
    "OBS_LEN",
    "PRED_LEN",
    "SDD_CLASSES",
    "SDD_VAL_VIDEOS",
    "SGAN_FOLDS",
    "WINDOW_LEN",
    "AgentTable",
    "DatasetError",
    "DatasetMissingError",
    "Homography",
    "TableWindows",
    "TranslatedWindows",
    "WindowBatch",
    "WindowMatch",
    "build_neighbours",
    "cache_dir",
    "check_goal_alignment",
    "finite_difference_velocity",
    "load_homography",
    "load_nsp_split",
    "load_raw_table",
    "load_sdd_raw",
    "load_sdd_trajnet",
    "load_sgan",
    "load_trajnet_table",
    "match_windows",
    "raw_videos",
    "raw_windows",
    "read_nsp_pickle",
    "read_raw_file",
    "read_sdd_ratios",
    "read_sgan_file",
    "read_trajnet_file",
    "read_ynet_goals",
    "recover_video",
    "sdd_nsp_splits",
    "sdd_table",
    "sgan_scene",
    "sgan_splits",
    "sgan_to_pixels",
    "sgan_windows",
    "split_by_videos",
    "translate_to_origin",
    "trajnet_videos",
    "trajnet_windows",
    "windows_from_table",
]
