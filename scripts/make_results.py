"""Assemble docs/RESULTS.md from the fragments the results scripts write to docs/results/*.md.

Each results script owns one fragment (and its JSON); this script only orders them, so any one
table can be regenerated without rerunning the others:

    python scripts/pam_prediction.py --workers 2      # docs/results/pam_prediction.{md,json}
    python scripts/bench_train_throughput.py          # docs/results/train_throughput.{md,json}
    python scripts/sim_baselines.py                   # docs/results/sim_baselines.{md,json}
    python scripts/sim_prediction.py                  # docs/results/sim_prediction.*, inverse.*
    python scripts/tracking.py                        # docs/results/tracking.{md,json}
    python scripts/tracking.py --robots panda --seeds 21 ... 50 --controllers pd pd_rbd_ff \
        pd_acrkn_ff mpc_ilqr mpc_qp mpc_ilqr_ct_fallback mpc_qp_ct_fallback --perturbed-runs 0 \
        --name tracking_wide                                          # tracking_wide.*
    python scripts/tracking.py --robots panda --seeds 51 ... 80 --controllers (the same) \
        --perturbed-runs 0 --name tracking_supervised                 # tracking_supervised.*
    python scripts/bench_mpc.py                       # docs/results/mpc_timing.{md,json}
    python scripts/mpc_optimality.py                  # docs/results/mpc_optimality.{md,json}
    python scripts/mpc_optimality.py --no-ipopt --sample-steps 75 150 ... 1500 \
        --out docs/results/mpc_optimality_grid                        # mpc_optimality_grid.*
    python scripts/make_results.py                    # docs/RESULTS.md
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = [
    "pam_prediction",
    "pam_prediction_action_cumsum_partial",
    "train_throughput",
    "sim_baselines",
    "sim_prediction",
    "inverse",
    "tracking",
    "tracking_wide",
    "tracking_supervised",
    "inverse_head_study",
    "mpc_timing",
    "mpc_optimality",
    "mpc_optimality_grid",
]

HEADER = """# Results

Every table below is written by a script in `scripts/` (named under each table, with the
machine, versions and seeds it ran with); `python scripts/make_results.py` puts the fragments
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
