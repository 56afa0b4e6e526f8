"""A small graph-network policy on graph observations (``observation.mode: graph``), trained
with MaskablePPO through the SB3 adapter (:class:`~carshare_agents.vec_env.CarShareVecEnv`).

:class:`GraphFeaturesExtractor` is an SB3 ``BaseFeaturesExtractor`` doing plain-torch message
passing over the observation's ``edge_index`` (no torch_geometric needed):

1. node embeddings ``h_v = MLP(node_features_v)``, edge embeddings ``g_e = MLP(edge_features_e)``;
2. ``rounds`` times: each edge ``e = (u, v)`` sends ``m_e = MLP([h_u, g_e])`` to ``v``; a node
   averages its incoming messages and updates ``h_v ← h_v + MLP([h_v, mean m])``;
3. the features handed to the actor and critic are: the embedding of the CAV's current node,
   the mean over all nodes, one embedding per exit slot (``MLP([h_u, h_v, g_e])`` of the edge
   in ``slot_edges[j]``, zeros where the slot is not legal) and the ``context`` vector.

So action ``1 + j`` is scored from the embedding of the edge behind slot ``j``. The weights do
not depend on the map's size; SB3 itself needs fixed shapes per env (one map per model).

    python -m carshare_agents.gnn_example --scenario paper_campus --timesteps 4096 --out runs/gnn

The command trains for ``--timesteps`` SB3 steps (one per CAV and env step), saves the model
(``--out``/model.zip) and prints the episode statistics of a greedy run on a held-out seed.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from carshare_env.config import deep_merge
from carshare_env.envs.masks import with_mask

GRAPH_MODE = {"observation": {"mode": "graph"}}


def _mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, n_out), nn.ReLU(), nn.Linear(n_out, n_out), nn.ReLU())


class GraphFeaturesExtractor(BaseFeaturesExtractor):
    """Message passing over ``edge_index`` (see the module docstring); ``hidden`` units, ``rounds``
    rounds."""

    def __init__(self, observation_space: spaces.Dict, hidden: int = 32, rounds: int = 2) -> None:
        need = {"node_features", "edge_features", "edge_index", "slot_edges", "context"}
        missing = need - set(observation_space.spaces)
        if missing:
            raise ValueError(
                "GraphFeaturesExtractor needs graph observations (observation.mode: graph);"
                f" missing keys {sorted(missing)}"
            )
        n_node = observation_space["node_features"].shape[-1]
        n_edge = observation_space["edge_features"].shape[-1]
        n_slots = observation_space["slot_edges"].shape[0]
        n_ctx = observation_space["context"].shape[0]
        super().__init__(observation_space, features_dim=hidden * (2 + n_slots) + n_ctx)
        self.hidden, self.rounds, self.n_slots = hidden, rounds, n_slots
        self.node_in = _mlp(n_node, hidden)
        self.edge_in = _mlp(n_edge, hidden)
        self.message = nn.ModuleList(_mlp(2 * hidden, hidden) for _ in range(rounds))
        self.update = nn.ModuleList(_mlp(2 * hidden, hidden) for _ in range(rounds))
        self.edge_out = _mlp(3 * hidden, hidden)

    def forward(self, obs: Mapping[str, th.Tensor]) -> th.Tensor:
        x = obs["node_features"]  # (B, N, Fn)
        ef = obs["edge_features"]  # (B, E, Fe)
        # the graph is fixed for an env: every row carries the same edge_index
        # (SB3 casts it to float)
        src, dst = obs["edge_index"][0].long()  # (E,), (E,)
        b, n, _ = x.shape
        h = self.node_in(x)  # (B, N, H)
        g = self.edge_in(ef)  # (B, E, H)
        deg = (
            th.zeros(n, device=x.device)
            .index_add_(0, dst, th.ones_like(dst, dtype=x.dtype))
            .clamp(min=1.0)
        )
        for msg, upd in zip(self.message, self.update):
            m = msg(th.cat([h[:, src], g], dim=-1))  # (B, E, H)
            agg = th.zeros_like(h).index_add_(1, dst, m) / deg[None, :, None]
            h = h + upd(th.cat([h, agg], dim=-1))
        current = (x[..., :1] * h).sum(
            1
        )  # (B, H): node_features[..., 0] is the one-hot of the current node
        pooled = h.mean(1)  # (B, H)
        slots = obs["slot_edges"].long()  # (B, S), -1 where the slot is not legal
        valid = (slots >= 0).unsqueeze(-1).to(h.dtype)
        e = slots.clamp(min=0)
        rows = th.arange(b, device=x.device)[:, None]
        edge_emb = (
            self.edge_out(th.cat([h[rows, src[e]], h[rows, dst[e]], g[rows, e]], dim=-1)) * valid
        )  # (B, S, H)
        return th.cat([current, pooled, edge_emb.reshape(b, -1), obs["context"]], dim=-1)


def make_model(
    venv,
    seed: int = 0,
    hidden: int = 32,
    rounds: int = 2,
    n_steps: int = 128,
    batch_size: int = 64,
    n_epochs: int = 4,
    learning_rate: float = 3e-4,
    net_arch: Sequence[int] = (64,),
):
    """MaskablePPO with :class:`GraphFeaturesExtractor` on a graph-observation VecEnv."""
    from sb3_contrib import MaskablePPO

    policy_kwargs = {
        "features_extractor_class": GraphFeaturesExtractor,
        "features_extractor_kwargs": {"hidden": hidden, "rounds": rounds},
        "net_arch": list(net_arch),
    }
    return MaskablePPO(
        "MultiInputPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        learning_rate=learning_rate,
        policy_kwargs=policy_kwargs,
        seed=seed,
        device="cpu",
        verbose=0,
    )


def greedy_episode(model, scenario: str, overrides: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """One episode of the parallel env with the model's deterministic masked actions; its
    statistics."""
    from carshare_agents.vec_env import episode_stats

    import carshare_env

    env = carshare_env.parallel_env(scenario, **deep_merge(dict(overrides), GRAPH_MODE))
    obs, infos = env.reset(seed=seed)
    invalid = 0
    while env.agents:
        agents = list(obs)
        views = [
            with_mask(obs[a], infos[a]) for a in agents
        ]  # wherever env.action_mask puts the mask
        batch = {k: np.stack([v[k] for v in views]) for k in views[0]}
        acts, _ = model.predict(
            batch, deterministic=True, action_masks=batch["action_mask"].astype(bool)
        )
        obs, _, _, _, infos = env.step({a: int(x) for a, x in zip(agents, acts)})
        invalid = sum(i["invalid_actions"] for i in infos.values())
    stats = episode_stats(env)
    stats["invalid_actions"] = int(invalid)
    return stats


def train_gnn(
    scenario: str = "paper_campus",
    total_timesteps: int = 4096,
    n_envs: int = 1,
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
    **model_kwargs: Any,
):
    """Train the graph policy for ``total_timesteps`` SB3 steps; returns the model."""
    from carshare_agents.vec_env import CarShareVecEnv

    th.set_num_threads(1)
    venv = CarShareVecEnv(
        scenario, n_envs=n_envs, overrides=deep_merge(dict(overrides or {}), GRAPH_MODE), seed=seed
    )
    model = make_model(venv, seed=seed, **model_kwargs)
    model.learn(total_timesteps=total_timesteps)
    return model


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--scenario", default="paper_campus", help="shipped scenario name or YAML path"
    )
    parser.add_argument(
        "--timesteps", type=int, default=4096, help="SB3 steps (one per CAV and env step)"
    )
    parser.add_argument(
        "--n-envs", type=int, default=1, help="env copies (each gives one slot per CAV)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--horizon-s",
        type=float,
        default=None,
        help="shorter episodes [s] (default: the scenario's)",
    )
    parser.add_argument(
        "--hidden", type=int, default=32, help="units of the message-passing layers"
    )
    parser.add_argument("--rounds", type=int, default=2, help="message-passing rounds")
    parser.add_argument(
        "--n-steps", type=int, default=128, help="PPO rollout length per VecEnv slot"
    )
    parser.add_argument(
        "--eval-seed", type=int, default=100, help="held-out seed of the greedy episode"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for model.zip and stats.json"
    )
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {} if args.horizon_s is None else {"horizon_s": args.horizon_s}
    model = train_gnn(
        args.scenario,
        args.timesteps,
        args.n_envs,
        args.seed,
        overrides,
        hidden=args.hidden,
        rounds=args.rounds,
        n_steps=args.n_steps,
        batch_size=min(64, args.n_steps),
    )
    stats = greedy_episode(model, args.scenario, overrides, args.eval_seed)
    stats["num_timesteps"] = int(model.num_timesteps)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        model.save(args.out / "model.zip")
        (args.out / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    print(
        json.dumps(
            {
                k: stats[k]
                for k in ("num_timesteps", "total_tasks", "peak_mean_aoi_s", "invalid_actions")
            }
        )
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
