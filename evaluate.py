r"""Evaluate routing policies over seeds (thin CLI; the logic is in carshare_env.evaluation).

python evaluate.py --scenario paper_campus --policies aoi_shortest_path,shortest_path \
    --seeds 5 --out runs/eval_paper
"""

import carshare_baselines  # noqa: F401  fills the policy registry

from carshare_env.evaluation.cli import main

try:  # trained-agent checkpoint loaders (the train extra)
    import carshare_agents  # noqa: F401
except ImportError:
    pass

if __name__ == "__main__":
    raise SystemExit(main())
