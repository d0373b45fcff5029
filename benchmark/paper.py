"""The paper's published numbers (Ota et al., ICML 2020), to set beside ours.

Table 1: the highest average return over five seeds within 1M steps, on gym's v2 MuJoCo tasks
(our suites run Gymnasium's v4 tasks, the closest that still install; Ant with its 111-d observation).
"""

TABLE1 = {
    "Hopper": {"SAC (OFE)": 3511.6, "SAC": 3316.6, "ML-SAC (1/3)": 750.5, "ML-SAC (OFE like)": 868.7,
               "TD3 (OFE)": 3488.3, "TD3": 3613.0, "PPO (OFE)": 2525.6, "PPO": 1753.5},
    "Walker2d": {"SAC (OFE)": 5237.0, "SAC": 3401.5, "ML-SAC (1/3)": 667.4, "ML-SAC (OFE like)": 627.4,
                 "TD3 (OFE)": 4915.1, "TD3": 4515.6, "PPO (OFE)": 3072.1, "PPO": 3016.7},
    "HalfCheetah": {"SAC (OFE)": 16964.1, "SAC": 14116.1, "ML-SAC (1/3)": 1956.9, "ML-SAC (OFE like)": 11345.5,
                    "TD3 (OFE)": 16259.5, "TD3": 13319.9, "PPO (OFE)": 3981.8, "PPO": 2860.4},
    "Ant": {"SAC (OFE)": 8086.2, "SAC": 5953.1, "ML-SAC (1/3)": 4950.9, "ML-SAC (OFE like)": 2368.3,
            "TD3 (OFE)": 8472.4, "TD3": 6148.6, "PPO (OFE)": 1782.3, "PPO": 1678.9},
    "Humanoid": {"SAC (OFE)": 9560.5, "SAC": 6092.6, "ML-SAC (1/3)": 3458.2, "ML-SAC (OFE like)": 331.7,
                 "TD3 (OFE)": 120.6, "TD3": 345.2, "PPO (OFE)": 670.3, "PPO": 652.4},
}


def table1(env_id: str, label: str):
    """The paper's Table 1 value for a task (any version) and a method label, or None."""
    return TABLE1.get(env_id.split("-")[0], {}).get(label)


def table1_ratio(env_id: str, algo: str):
    """The paper's OFE/raw ratio of Table 1 values for one algorithm on one task, or None."""
    ofe, raw = table1(env_id, f"{algo} (OFE)"), table1(env_id, algo)
    return ofe / raw if ofe and raw else None
