"""The paper's reported numbers (§III), for the side-by-side columns of the report.

Transcribed from the paper's Tables II–V and the text of Figs. 3–4. Keys follow our row
labels: ``era@ep{N}`` (ERA after N refinement episodes), ``era-norphys`` and ``era-nocws``
(at the ablation checkpoint), ``era-{25,50}pct``, ``vpf``, ``bc``, ``bc-{25,50}pct``, ``ppo``, ``mpc``.
"""

from __future__ import annotations

#: The paper's refinement checkpoints (Ep. 0 … 700) and the one it deploys (Ep. 100).
CHECKPOINTS = tuple(range(0, 701, 100))
DEPLOYED_EPISODE = 100
#: The paper's benchmark protocol: episodes per block and the step limit of each.
BENCH_EPISODES, BENCH_MAX_STEPS = 10, 2000

#: Table II columns, in order.
TABLE2_COLUMNS = ("success_rate", "collision_rate", "warning_rate", "goal_reach_rate", "avg_steps",
                  "reaction_time_ms", "bank_size")


def _rows(text: str) -> dict[str, dict[str, float | None]]:
    out = {}
    for line in text.strip().splitlines():
        label, *vals = line.split()
        out[label] = {c: (None if v == "-" else int(v) if c == "bank_size" else float(v))
                      for c, v in zip(TABLE2_COLUMNS, vals)}
    return out


#: Table II (unified metrics) per block.
TABLE2 = {
    "medium": _rows("""
era@ep0 0.2239 0.0157 0.7604 1.0 552.6 1.3268 27075
era@ep100 0.5323 0.0502 0.4175 0.7 331.9 1.4603 30650
era@ep200 0.5006 0.0603 0.4390 0.6 456.6 1.6430 34252
era@ep300 0.4736 0.0789 0.4475 0.9 296.0 1.5690 37521
era@ep400 0.4869 0.0825 0.4306 1.0 201.4 1.7215 40648
era@ep500 0.5021 0.0826 0.4153 1.0 220.4 1.5313 43677
era@ep600 0.5585 0.0713 0.3702 1.0 135.7 1.8384 46570
era@ep700 0.4949 0.0907 0.4144 1.0 202.9 1.8631 49545
era-norphys 0.5323 0.0502 0.4175 0.7 331.9 1.4343 30650
era-nocws 0.4010 0.0500 0.5490 1.0 175.2 1.5569 28034
vpf 0.6021 0.0000 0.3979 1.0 443.9 0.5718 -
bc 0.5256 0.0422 0.4322 0.3 1159.2 0.5794 -
mpc 0.3273 0.0350 0.6376 1.0 248.7 29.0837 -
ppo 0.2003 0.0082 0.7915 1.0 742.3 2.7772 -
era-25pct 0.4144 0.0676 0.5179 1.0 192.6 1.6180 10064
bc-25pct 0.4896 0.0577 0.4527 1.0 154.4 0.5712 -
era-50pct 0.3658 0.0515 0.5827 1.0 197.5 1.2994 15812
bc-50pct 0.3991 0.0731 0.5278 1.0 224.5 0.5809 -
"""),
    "extreme": _rows("""
era@ep0 0.0101 0.0225 0.9674 1.0 852.2 1.3714 27075
era@ep100 0.2464 0.1342 0.6195 0.5 931.4 1.4028 30650
era@ep200 0.1346 0.1783 0.6871 1.0 640.3 1.4254 34252
era@ep300 0.1787 0.1716 0.6497 0.9 837.6 1.3495 37521
era@ep400 0.1530 0.1907 0.6563 0.8 638.9 1.4811 40648
era@ep500 0.1824 0.1550 0.6626 1.0 493.5 1.5953 43677
era@ep600 0.1836 0.1737 0.6428 1.0 527.3 1.3731 46570
era@ep700 0.1979 0.1659 0.6361 0.9 994.6 1.3985 49545
era-norphys 0.2464 0.1342 0.6195 0.5 931.4 1.4945 30650
era-nocws 0.0976 0.1225 0.7799 1.0 277.1 1.4808 28034
vpf 0.1679 0.0188 0.8134 1.0 940.9 0.6212 -
bc 0.1347 0.1472 0.7181 0.5 1345.2 0.5552 -
mpc 0.0320 0.0925 0.8755 1.0 306.6 26.0540 -
ppo 0.0075 0.0233 0.9693 1.0 894.0 2.2571 -
era-25pct 0.0984 0.1552 0.7465 0.9 663.5 1.3598 10064
bc-25pct 0.1336 0.1625 0.7039 1.0 194.1 0.6181 -
era-50pct 0.0928 0.1051 0.8021 0.3 1459.4 1.3606 15812
bc-50pct 0.0987 0.1449 0.7564 1.0 217.5 0.5478 -
"""),
}

#: Table III (goal-reached episodes only): success, collision, warning, avg steps.
TABLE3_COLUMNS = ("cond_success_rate", "cond_collision_rate", "cond_warning_rate", "cond_avg_steps")


def _cond(text: str) -> dict[str, dict[str, float]]:
    return {label: dict(zip(TABLE3_COLUMNS, map(float, vals)))
            for label, *vals in (line.split() for line in text.strip().splitlines())}


TABLE3 = {
    "medium": _cond("""
era@ep0 0.2239 0.0157 0.7604 552.6
era@ep100 0.4549 0.0587 0.4864 157.7
era@ep200 0.3977 0.0733 0.5290 144.0
era@ep300 0.4572 0.0831 0.4597 208.8
era@ep400 0.4869 0.0825 0.4306 201.4
era@ep500 0.5021 0.0826 0.4153 220.4
era@ep600 0.5585 0.0713 0.3702 135.7
era@ep700 0.4949 0.0907 0.4144 202.9
vpf 0.6021 0.0000 0.3979 443.9
bc 0.3769 0.0585 0.5645 256.7
mpc 0.3273 0.0350 0.6376 248.7
ppo 0.2003 0.0082 0.7915 742.3
"""),
    "extreme": _cond("""
era@ep0 0.0101 0.0225 0.9674 852.2
era@ep100 0.0658 0.1653 0.7689 215.8
era@ep200 0.1346 0.1783 0.6871 640.3
era@ep300 0.1785 0.1735 0.6480 711.9
era@ep400 0.1500 0.1949 0.6551 305.5
era@ep500 0.1824 0.1550 0.6626 493.5
era@ep600 0.1836 0.1737 0.6428 527.3
era@ep700 0.1938 0.1689 0.6373 887.8
vpf 0.1679 0.0188 0.8134 940.9
bc 0.0919 0.0987 0.8094 741.6
mpc 0.0320 0.0925 0.8755 306.6
ppo 0.0075 0.0233 0.9693 894.0
"""),
}

#: Table IV (Jetson Orin Nano, ms): stage -> (FP32, FP16).
TABLE4 = {"encoder": (0.898, 0.970), "knowledge_bank": (2.546, 3.418), "stabilizer": (0.556, 0.767),
          "action_fusion": (1.183, 1.365), "end_to_end": (7.649, 9.414)}
FOOTPRINT = {"parameters_mb": 0.33, "bank_payload_mb": 15.43}
"""The deployed checkpoint's footprint (its bank: Table V's at ``DEPLOYED_EPISODE``)."""

#: Table V (CUDA retrieval, top-5, N = 256 queries): episodes -> (bank size, payload MB, mean ms, p95 ms).
TABLE5 = {0: (27075, 13.63, 4.126, 4.819), 100: (30650, 15.43, 4.982, 5.052), 200: (34252, 17.25, 5.490, 5.547),
          300: (37521, 18.89, 5.803, 5.854), 400: (40648, 20.47, 6.199, 6.244), 500: (43677, 21.99, 6.604, 6.662),
          600: (46570, 23.45, 6.989, 7.055), 700: (49545, 24.95, 7.387, 7.451)}

#: Fig. 3: one-step latent MSE, global latent variance, explained variance.
FIG3 = {"mse": 0.61, "latent_variance": 4.0275, "explained_variance": 0.848}
