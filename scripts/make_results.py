"""Assemble docs/RESULTS.md from the fragments the results scripts write to docs/results/*.md.

Each results script owns one fragment (and its JSON); this script only orders them, so any one
table can be regenerated without rerunning the others:

    python -m scripts.demo_results                    # docs/results/demo.{md,json} (the README's demo table)
    python -m scripts.pam_prediction --workers 2      # docs/results/pam_prediction.{md,json}
    python -m scripts.bench_train_throughput          # docs/results/train_throughput.{md,json}
    python -m scripts.sim_baselines                   # docs/results/sim_baselines.{md,json}
    python -m scripts.sim_prediction                  # docs/results/sim_prediction.*, inverse.*
    python -m scripts.tracking                        # docs/results/tracking.{md,json}
    python -m scripts.tracking --robots panda --seeds 21 ... 50 --controllers pd pd_rbd_ff \
        pd_acrkn_ff mpc_ilqr mpc_qp mpc_ilqr_ct_fallback mpc_qp_ct_fallback --perturbed-runs 0 \
        --name tracking_wide                                          # tracking_wide.*
    python -m scripts.tracking --robots panda --seeds 51 ... 80 --controllers (the same) \
        --perturbed-runs 0 --name tracking_supervised                 # tracking_supervised.*
    python -m scripts.tracking_fresh --sources ...    # tracking_fresh.* (docs/experiments.md)
    python -m scripts.bench_mpc                       # docs/results/mpc_timing.{md,json}
    python -m scripts.mpc_optimality                  # docs/results/mpc_optimality.{md,json}
    python -m scripts.mpc_optimality --no-ipopt --sample-steps 75 150 ... 1500 \
        --out docs/results/mpc_optimality_grid                        # mpc_optimality_grid.*
    python -m scripts.lost_references --robot panda --seeds 60 61 65 75 76 \
        --out docs/results/lost_references                            # lost_references.*
    python -m scripts.robustness                      # docs/results/robustness.{md,json}
    python -m scripts.make_results                    # docs/RESULTS.md
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = [
    "demo",
    "pam_prediction",
    "pam_prediction_action_cumsum_partial",
    "train_throughput",
    "sim_baselines",
    "sim_prediction",
    "inverse",
    "tracking",
    "tracking_wide",
    "tracking_supervised",
    "tracking_fresh",
    "inverse_head_study",
    "mpc_timing",
    "mpc_optimality",
    "mpc_optimality_grid",
    "robustness",
]

HEADER = """# Results

Every table below is written by a script in `scripts/` (named under each table, with the
machine, versions and seeds it ran with); `python -m scripts.make_results` puts the fragments
in `docs/results/*.md` together into this page. The same numbers are in `docs/results/*.json`;
plot paths are relative to `docs/`.
Machines here are shared and noisy: timings are medians, and comparisons are made in one run.
"""


def main() -> int:
    parts = [HEADER]
    results = ROOT / "docs" / "results"
    names = ORDER + sorted(
        p.stem for p in results.glob("*.md") if p.stem not in ORDER and not p.stem.endswith("_smoke")
    )
    for name in names:
        path = results / f"{name}.md"
        if path.is_file():
            parts.append(path.read_text().strip() + "\n")
    (ROOT / "docs" / "RESULTS.md").write_text("\n".join(parts))
    print(f"wrote {ROOT / 'docs' / 'RESULTS.md'} from {len(parts) - 1} fragments")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
