"""Evaluation: policies from ``policy.npz``, seeded batched rollouts, Table III metrics and media.

* ``policy``: ``load_policy`` (deterministic or sampled JAX policy from a policy file);
* ``rollout``: ``RolloutConfig``, ``Trajectory``, ``rollout``, ``combine_policies``, ``select_episodes``;
* ``metrics``: ``episode_metrics``, ``summarize``, ``markdown_table`` (the paper's Table III layout);
* ``media``: videos, filmstrips and MuJoCo 3-D views of recorded episodes.
"""

from mjxcath.eval.media import (
    render_3d,
    save_filmstrip,
    strip_indices,
    tile_grid,
    view_of,
    write_filmstrip,
    write_video,
)
from mjxcath.eval.metrics import (
    active_mask,
    episode_metrics,
    finite_or_none,
    markdown_table,
    pick_episodes,
    summarize,
)
from mjxcath.eval.policy import (
    POLICY_MODES,
    PolicyApply,
    has_distribution,
    load_policy,
    obs_type_of,
    read_meta,
    sample_tanh_normal,
    tanh_normal_std,
)
from mjxcath.eval.rollout import RolloutConfig, Trajectory, combine_policies, rollout, select_episodes

__all__ = [
    "POLICY_MODES",
    "PolicyApply",
    "RolloutConfig",
    "Trajectory",
    "active_mask",
    "combine_policies",
    "episode_metrics",
    "finite_or_none",
    "has_distribution",
    "load_policy",
    "markdown_table",
    "obs_type_of",
    "pick_episodes",
    "read_meta",
    "render_3d",
    "rollout",
    "sample_tanh_normal",
    "save_filmstrip",
    "select_episodes",
    "strip_indices",
    "summarize",
    "tanh_normal_std",
    "tile_grid",
    "view_of",
    "write_filmstrip",
    "write_video",
]
