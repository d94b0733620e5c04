"""Whole configurations set by one option: `goid train --preset paper | anchor` (docs/design.md §5).

`paper` is every node's defaults: the GOID paper's learner (γ 0.998, λ 0.995, (32, 32) actor with a
learned std, time-outs bootstrapped, the MLP critic) on the anchor's environments. `anchor` is the
learning configuration of GoalGAN's own code (florensacc/rllab-curriculum, `maze_gan.py`,
`maze_gan_algo.py`, rllab's `batch_polopt.py`, `sampler/base.py`, `gaussian_mlp_policy.py`,
`maze_evaluate.py`), field by field with the file each value comes from in the design doc.
A preset's values come before the run's own `--param` overrides, which win.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "anchor": {
        "sim": {
            "horizon": 500,  # maze_gan.py: horizon 500 for maze_id 11
            "evaluate_horizon": 400,  # maze_evaluate.py: max_path_length = 400 when measuring coverage
            "goal_order": "each_once_first",  # UniformListStateGenerator(with_replacement=False)
        },
        "learner": {
            "gamma": 0.99,  # maze_gan.py: discount 0.99
            "lam": 1.0,  # rllab batch_polopt.py: gae_lambda=1 (maze_gan_algo.py passes none)
            "bootstrap_timeouts": False,  # rllab sampler/base.py: 0 appended after every path's last step
            "actor_hidden_sizes": [64, 64],  # maze_gan_algo.py: GaussianMLPPolicy(hidden_sizes=(64, 64))
            "actor_init": "glorot",  # rllab network.py: GlorotUniform weights, zero biases, output_gain 1
            "learn_std": False,  # maze_gan.py: learn_std False, policy_init_std 1
            "init_log_std": 0.0,
        },
        "curriculum": {
            "noise_variance": 0.25,  # maze_gan.py: goal_noise_level 0.5, a standard deviation
            "gan_replay_distance": 0.3,  # maze_gan.py: replay_buffer True, coll_eps 0.3 (GoalGAN only)
            "gan_on_policy_steps": 10_000,  # maze_gan.py: add_on_policy True; goal_env.py: size=10000
        },
    },
}
# The critic of each preset (goid train's own --value-baseline option): the anchor's LinearFeatureBaseline.
PRESET_VALUE_BASELINE = {"paper": "mlp", "anchor": "linear"}


def preset_parameters(preset: str) -> dict[str, dict[str, Any]]:
    """Each node's parameters of `preset` (copies), KeyError for an unknown name."""
    return {node: dict(values) for node, values in PRESETS[preset].items()}
