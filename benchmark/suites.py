"""The benchmark suites, as plain data: which script, flags, tasks, seeds and budget each run gets.

A run's command line is what a person would type: `python <script> --env-id <env> --seed <s>
--total-timesteps <T> <method flags> <task flags> <suite flags> --output-dir <results>/<env>/<method>/seed<s>`.
"""

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Method:
    label: str  # as the paper's tables name it
    script: str
    flags: tuple = ()
    algo: str = ""  # SAC, TD3 or PPO: OFE/raw ratios pair methods of one algorithm
    role: str = ""  # "ofe" or "raw" for the ratio; "" for neither
    ofe_depth: bool = True  # takes the paper's per-task OFENet depth (--ofe-layers)
    task_flags: bool = True  # takes the paper's per-task observation (ENV_FLAGS: Ant's 111-d); False: Gymnasium's


NO_TERMINATION = ("--env-kwargs", '{"terminate_when_unhealthy": false}')
METHODS = {
    "sac-ofe": Method("SAC (OFE)", "sac_ofe.py", (), "SAC", "ofe"),
    "sac": Method("SAC", "sac_ofe.py", ("--no-ofe",), "SAC", "raw", ofe_depth=False),
    "ml-sac-third": Method("ML-SAC (1/3)", "ml_sac.py", ("--ml-size", "third"), "SAC", ofe_depth=False),
    "ml-sac-ofe-like": Method("ML-SAC (OFE like)", "ml_sac.py", ("--ml-size", "ofe-like"), "SAC", ofe_depth=False),
    "td3-ofe": Method("TD3 (OFE)", "td3_ofe.py", (), "TD3", "ofe"),
    "td3": Method("TD3", "td3_ofe.py", ("--no-ofe",), "TD3", "raw", ofe_depth=False),
    "ppo-ofe": Method("PPO (OFE)", "ppo_ofe.py", (), "PPO", "ofe"),
    "ppo": Method("PPO", "ppo_ofe.py", ("--no-ofe",), "PPO", "raw", ofe_depth=False),
    # Why PPO (OFE) trails PPO (issue 12): features that do not drift, and features of unit scale
    "ppo-ofe-freeze": Method("PPO (OFE) freeze-ofe", "ppo_ofe.py", ("--freeze-ofe",), "PPO"),
    "ppo-ofe-standardize": Method("PPO (OFE) standardised z_o", "ppo_ofe.py", ("--ofe-standardize",), "PPO"),
    # and smaller steps: one Adam step moves the policy's output ~11x more on z_o than on o (issue 12)
    "ppo-ofe-lr3e-5": Method("PPO (OFE) lr 3e-5", "ppo_ofe.py", ("--learning-rate", "3e-5"), "PPO"),
    # Issue 19's arms: where and why the features hurt PPO on Hopper and Walker2d. Which network reads z_o,
    "ppo-ofe-obs-obs": Method("PPO (OFE) actor obs, critic obs", "ppo_ofe.py",
                              ("--actor-input", "obs", "--critic-input", "obs"), "PPO"),
    "ppo-ofe-actor-obs": Method("PPO (OFE) actor obs, critic z_o", "ppo_ofe.py", ("--actor-input", "obs"), "PPO"),
    "ppo-ofe-critic-obs": Method("PPO (OFE) actor z_o, critic obs", "ppo_ofe.py", ("--critic-input", "obs"), "PPO"),
    # item 6: a critic on z_o fits its own rollout more closely (explained variance after the epochs 0.72-0.76,
    # 0.65-0.68 on the next rollout) than on o, and it alone cost Hopper seed 1 most of the control's score: do
    # fewer passes of the value loss, a looser fit to each rollout, help it?
    "ppo-ofe-actor-obs-ve3": Method("PPO (OFE) actor obs, critic z_o, 3 value epochs", "ppo_ofe.py",
                                    ("--actor-input", "obs", "--value-epochs", "3"), "PPO"),
    # capacity (with its raw control), the features' width, their drift, pre-training on the agent's scale,
    "ppo-ofe-h256": Method("PPO (OFE) hidden 256", "ppo_ofe.py", ("--hidden-dim", "256"), "PPO"),
    "ppo-h256": Method("PPO hidden 256", "ppo_ofe.py", ("--no-ofe", "--hidden-dim", "256"), "PPO", ofe_depth=False),
    "ppo-ofe-aux256": Method("PPO (OFE) 256 aux updates per rollout", "ppo_ofe.py",
                             ("--ofe-updates-per-rollout", "256"), "PPO"),
    "ppo-ofe-ofelr3e-5": Method("PPO (OFE) ofe-lr 3e-5", "ppo_ofe.py", ("--ofe-lr", "3e-5"), "PPO"),
    "ppo-ofe-pretrain-norm": Method("PPO (OFE) pre-trained normalised", "ppo_ofe.py", ("--ofe-pretrain-normalized",),
                                    "PPO"),
    # and episodes that do not end in a fall (a diagnostic, not the paper's setting)
    "ppo-ofe-noterm": Method("PPO (OFE) no termination", "ppo_ofe.py", NO_TERMINATION, "PPO"),
    "ppo-noterm": Method("PPO no termination", "ppo_ofe.py", ("--no-ofe", *NO_TERMINATION), "PPO", ofe_depth=False),
    # Figure 4: the ablations of SAC (OFE) on Ant
    "sac-no-aux": Method("SAC no-aux", "sac_ofe.py", ("--no-aux",), "SAC"),
    "sac-no-bn": Method("SAC no-bn", "sac_ofe.py", ("--no-bn",), "SAC"),
    "sac-same-params": Method("SAC same-params", "sac_ofe.py", ("--same-params",), "SAC"),
    "sac-freeze-ofe": Method("SAC freeze-ofe", "sac_ofe.py", ("--freeze-ofe",), "SAC"),
    # and its context (issue 57): the pair on Gymnasium's default observation, Ant-v4's 27-d without contact forces
    "sac-obs27": Method("SAC 27-d obs", "sac_ofe.py", ("--no-ofe",), "SAC", ofe_depth=False, task_flags=False),
    "sac-ofe-obs27": Method("SAC (OFE) 27-d obs", "sac_ofe.py", (), "SAC", task_flags=False),
    # Issue 39: the authors' release keeps SAC's temperature fixed (reward scale 5, alpha 0.2 in today's terms); ours
    # tunes it from 1.0. The same pair with the release's fixed temperature: does OFE / raw move towards its 0.88x?
    "sac-ofe-alpha0.2": Method("SAC (OFE) alpha 0.2", "sac_ofe.py", ("--no-autotune", "--alpha", "0.2"), "SAC", "ofe"),
    "sac-alpha0.2": Method("SAC alpha 0.2", "sac_ofe.py", ("--no-ofe", "--no-autotune", "--alpha", "0.2"), "SAC", "raw",
                           ofe_depth=False),
    # Issue 39, item 5: one network on the observation inside the OFE pipeline (PPO's control of issue 19)
    "sac-ofe-actor-obs": Method("SAC (OFE) actor obs, critics z_oa", "sac_ofe.py", ("--actor-input", "obs"), "SAC"),
    "sac-ofe-critic-obs": Method("SAC (OFE) actor z_o, critics obs", "sac_ofe.py", ("--critic-input", "obs"), "SAC"),
}
# Issue 19: z_o's width (the default adds 240 units). 60 (6 layers of 10) reached PPO on Hopper and Walker2d at 300k;
# 64 is the nearest width that HalfCheetah's 8 layers divide (8 of 8), for `ppo-cheetah`.
for units in (24, 60, 64, 120):
    METHODS[f"ppo-ofe-u{units}"] = Method(f"PPO (OFE) {units} units", "ppo_ofe.py", ("--ofe-units", str(units)), "PPO")
# Figure 5: an 8-layer OFENet of 4 to 128 units per layer on HalfCheetah
for units in (4, 8, 16, 32, 64, 128):
    METHODS[f"sac-ofe-u{units}"] = Method(f"OFE {units}x8", "sac_ofe.py", ("--ofe-layers", "8", "--ofe-units",
                                                                            str(8 * units)), "SAC", ofe_depth=False)

# The paper's appendix: the DenseNet depth its architecture search chose per task (all Swish).
OFE_DEPTH = {"Hopper": 6, "Walker2d": 6, "HalfCheetah": 8, "Ant": 6, "Humanoid": 8}
# The paper's Ant observation is 111-d, contact forces included: Ant-v4 gives it with this option.
ENV_FLAGS = {"Ant-v4": ("--env-kwargs", '{"use_contact_forces": true}')}

# Tiny budgets for the smoke suite: every phase of every script in seconds. 400 steps, a checkpoint from step 250 on
# (at an episode's end, PPO's at its rollout's end at 300) that the run removes when it finishes at 400.
_TINY = ("--learning-starts", "200", "--ofe-pretrain-steps", "50", "--eval-frequency", "200", "--eval-episodes", "2")
SMOKE_FLAGS = {
    "sac_ofe.py": _TINY + ("--batch-size", "64", "--ofe-batch-size", "64"),
    "td3_ofe.py": _TINY + ("--batch-size", "64", "--ofe-batch-size", "64"),
    "ppo_ofe.py": _TINY + ("--horizon", "100", "--minibatch-size", "50", "--update-epochs", "2"),
    "ml_sac.py": tuple(f.replace("--ofe-", "--ml-") for f in _TINY) + ("--batch-size", "64", "--ml-batch-size", "64"),
}


@dataclass(frozen=True)
class Suite:
    description: str
    envs: tuple
    methods: tuple
    seeds: int
    total_timesteps: int
    window: int = 100_000  # actual score: mean step score over the last `window` steps
    flags: tuple = ()  # for every run
    script_flags: dict = field(default_factory=dict)  # per script
    checkpoint_frequency: int = 50_000
    borrow: tuple = ()  # suites whose finished runs of the same command stand for this suite's (not run again)


SUITES = {
    "smoke": Suite("every script and a few flags on Hopper-v4, tiny budgets: a minute or two",
                   ("Hopper-v4",), ("sac-ofe", "sac", "sac-no-bn", "td3-ofe", "ppo-ofe", "ml-sac-third"), 2, 400,
                   window=200, script_flags=SMOKE_FLAGS, checkpoint_frequency=250),
    # the time is the plan's (--dry-run), from EST_SPS: 2.4 CPU-hours on the Xeon, 3.2 on the AMD EPYC
    "quick": Suite("SAC (OFE) against SAC on HalfCheetah-v4 and Hopper-v4, 30k steps: 1.2 h on 2 workers of the Intel "
                   "Xeon, 1.6 h of the AMD EPYC (--dry-run: this machine's)",
                   ("HalfCheetah-v4", "Hopper-v4"), ("sac-ofe", "sac"), 3, 30_000, window=10_000,
                   flags=("--learning-starts", "5000", "--ofe-pretrain-steps", "5000", "--eval-frequency", "2500"),
                   checkpoint_frequency=10_000),
    # The early-learning picture of Table 1's main claim on four of its tasks (issue 20): the paper's depth per task,
    # 10k random steps, 10k pre-training updates (the scripts' defaults), evaluation every 5k steps.
    "short": Suite("SAC (OFE) against SAC on Hopper, Walker2d, HalfCheetah and Ant (111-d), 50k steps, 3 seeds",
                   ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4", "Ant-v4"), ("sac-ofe", "sac"), 3, 50_000,
                   window=10_000, checkpoint_frequency=10_000),
    # Issue 39, item 1: the `short` suite's settings with the release's fixed temperature, on the two tasks where
    # SAC (OFE) trailed SAC at 50k.
    "short-alpha": Suite("the `short` suite's SAC (OFE) and SAC with a fixed alpha 0.2, Walker2d-v4 and Ant-v4 (111-d)",
                         ("Walker2d-v4", "Ant-v4"), ("sac-ofe-alpha0.2", "sac-alpha0.2"), 3, 50_000,
                         window=10_000, checkpoint_frequency=10_000),
    # Issue 39, item 2: the paper's main claim where it is largest, at the budget recent papers report first (TD7's
    # 300k): the paper's depth, 10k random steps, 10k pre-training updates, an evaluation of 10 episodes every 5k
    # steps; actual score over the last 50k steps.
    "medium": Suite("SAC (OFE) against SAC on Walker2d-v4 and Ant-v4 (111-d), 300k steps, 3 seeds",
                    ("Walker2d-v4", "Ant-v4"), ("sac-ofe", "sac"), 3, 300_000, window=50_000,
                    checkpoint_frequency=10_000),
    # Issue 39, item 2: the fixed temperature of short-alpha moved Ant's ratio at 50k (0.60 tuned, 0.99 fixed), so
    # the fixed pair runs to 300k too; after `medium`, the scripts' default
    "medium-alpha": Suite("SAC (OFE) against SAC with alpha fixed at 0.2 on Walker2d-v4 and Ant-v4 (111-d), 300k steps",
                          ("Walker2d-v4", "Ant-v4"), ("sac-ofe-alpha0.2", "sac-alpha0.2"), 3, 300_000, window=50_000,
                          checkpoint_frequency=10_000),
    # Issue 39, item 5, where SAC (OFE) trails SAC at 300k: which network z_o fails, 2 seeds at 150k first (beside
    # `medium`'s sac-ofe and sac, whose runs to 150k are these' references)
    "medium-arms": Suite("SAC (OFE) with the actor or the critics on the observation, Walker2d-v4 and Ant-v4 (111-d), "
                         "150k steps, 2 seeds", ("Walker2d-v4", "Ant-v4"), ("sac-ofe-actor-obs", "sac-ofe-critic-obs"),
                         2, 150_000, window=50_000, checkpoint_frequency=10_000),
    "ppo": Suite("PPO (OFE) against PPO on Hopper-v4, Walker2d-v4 and HalfCheetah-v4, 300k steps: about 6 CPU-hours",
                 ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4"), ("ppo-ofe", "ppo"), 3, 300_000),
    "ppo-diagnosis": Suite("PPO (OFE) on Hopper-v4: frozen features, standardised features, a smaller step; 150k steps",
                           ("Hopper-v4",), ("ppo-ofe-freeze", "ppo-ofe-standardize", "ppo-ofe-lr3e-5"), 2, 150_000,
                           window=50_000),
    "ppo-arms": Suite("issue 19's arms of PPO (OFE) beside PPO (OFE) and PPO on Hopper-v4 and Walker2d-v4, 150k steps",
                      ("Hopper-v4", "Walker2d-v4"),
                      ("ppo-ofe", "ppo", "ppo-ofe-obs-obs", "ppo-ofe-actor-obs", "ppo-ofe-critic-obs", "ppo-ofe-noterm",
                       "ppo-noterm", "ppo-ofe-h256", "ppo-h256", "ppo-ofe-u24", "ppo-ofe-u60", "ppo-ofe-u120",
                       "ppo-ofe-aux256", "ppo-ofe-ofelr3e-5", "ppo-ofe-pretrain-norm", "ppo-ofe-actor-obs-ve3"), 2,
                      150_000, window=50_000),
    # Issue 19: the arms that beat the default PPO (OFE) on both tasks at 150k, at the `ppo` suite's budget and
    # seeds: the critic alone on z_o and the control on both seeds; 256 OFENet updates a rollout, 60 OFENet units
    # (z_o 71-d and 77-d), and a tenth of the OFENet's learning rate, on each task's mean; 120 units last (both its
    # means above the default's, both below 60 units'). Raw PPO runs here again so that the report has its OFE / raw
    # from one machine (a run repeats itself on one CPU model only); the default's 300k runs are the `ppo` suite's.
    "ppo-arms-300k": Suite("issue 19's arms that beat the default at 150k, beside PPO, Hopper-v4 and Walker2d-v4, 300k",
                           ("Hopper-v4", "Walker2d-v4"),
                           ("ppo-ofe-aux256", "ppo-ofe-u60", "ppo-ofe-ofelr3e-5", "ppo-ofe-actor-obs",
                            "ppo-ofe-obs-obs", "ppo-ofe-u120", "ppo"), 3,
                           300_000),
    # Issue 19: the `ppo` suite's HalfCheetah-v4 rows (the default and PPO: the same command lines as `--suite ppo
    # --envs HalfCheetah-v4`), beside the documented option `--ofe-updates-per-rollout 256`, on one machine: does the
    # option keep the default's lead where episodes never end in a fall? And the narrow OFENet, 64 units, that
    # reached PPO on Hopper and Walker2d in `ppo-arms-300k`: does it keep the lead too?
    # issue 39, item 6: the control with both networks on the observation inside the OFE pipeline, which scored 1.07x
    # and 1.35x PPO on Hopper and Walker2d (ppo-arms-300k): how much of HalfCheetah's lead is z_o's
    "ppo-cheetah": Suite("PPO (OFE), its 256-update option, 64 OFENet units, the obs/obs control and PPO on "
                         "HalfCheetah-v4, 3 seeds, 300k", ("HalfCheetah-v4",),
                         ("ppo-ofe-aux256", "ppo", "ppo-ofe", "ppo-ofe-u64", "ppo-ofe-obs-obs"), 3, 300_000),
    "paper": Suite("Table 1: five tasks x eight methods x five seeds x 1M steps",
                   ("Hopper-v4", "Walker2d-v4", "HalfCheetah-v4", "Ant-v4", "Humanoid-v4"),
                   ("sac-ofe", "sac", "ml-sac-third", "ml-sac-ofe-like", "td3-ofe", "td3", "ppo-ofe", "ppo"), 5,
                   1_000_000),
    "ablation": Suite("Figure 4: SAC (OFE) on Ant-v4 and its ablations, five seeds x 1M steps", ("Ant-v4",),
                      ("sac-ofe", "sac-no-aux", "sac-no-bn", "sac-same-params", "sac-freeze-ofe", "sac"), 5,
                      1_000_000),
    # Issue 57: Figure 4 at `medium`'s budget and settings, and its context on Ant-v4's default 27-d observation.
    # Full and original are `medium`'s Ant runs (the same commands): the plan takes them from its folder (borrow).
    "medium-ablation": Suite("Figure 4 at 300k: SAC (OFE) on Ant-v4 (111-d), its four ablations and SAC, 3 seeds, "
                             "and the pair on the 27-d observation", ("Ant-v4",),
                             ("sac-ofe", "sac", "sac-same-params", "sac-freeze-ofe", "sac-no-bn", "sac-no-aux",
                              "sac-obs27", "sac-ofe-obs27"), 3, 300_000, window=50_000, checkpoint_frequency=10_000,
                             borrow=("medium",)),
    # Issue 58: the paper's largest SAC gain, on Gymnasium's 376-d Humanoid-v4 (the 84 contact forces out of the
    # OFENet's target, as the release), with the paper's 8 layers; `medium-ablation`'s settings otherwise. A SAC
    # (OFE) run here is ~6 h (TASK_SPEED), under the 10 h: 300k steps, not 200k.
    "humanoid": Suite("SAC (OFE) against SAC on Humanoid-v4 (376-d), 300k steps, 3 seeds", ("Humanoid-v4",),
                      ("sac-ofe", "sac"), 3, 300_000, window=50_000, checkpoint_frequency=10_000),
    "dimensionality": Suite("Figure 5: an 8-layer OFENet of 4 to 128 units per layer on HalfCheetah-v4, five seeds",
                            ("HalfCheetah-v4",), tuple(f"sac-ofe-u{u}" for u in (4, 8, 16, 32, 64, 128)), 5,
                            1_000_000),
}

# Env steps per second of one run with one torch thread, two runs side by side on this project's 2-core machines,
# over whole runs (random phase and pre-training included), for --dry-run's estimate of CPU-hours, per CPU model (its
# /proc/cpuinfo model name): (with an OFENet, without), rounded. The Intel Xeon: SAC from the `short` suite's 14
# finished runs (50k steps over their mean seconds: 27 SPS with an OFENet, 92 without; a run took 20% less to 48%
# more than the mean, with the load beside it; docs/results/short/README.md), PPO from `ppo-arms` (120-260 and 620-1420
# SPS), the others from docs/learning-checks.md. The AMD EPYC: the median over its stored runs' run_summary.json
# (2026-12-16 to 24; the name covers machines of different speeds, so each spans several-fold): SAC (OFE) 21 (22 runs,
# 7.8-43.2), SAC 61 (22 runs, 13.1-100.7), PPO (OFE) 145 (74 runs, 48.8-271.0), PPO 300 (15 runs, 218.5-559.1); where
# it ran no such run, the Xeon's figure times SAC's ratio (21 / 27 with an OFENet, 61 / 90 without). It said 11 and 36
# for SAC (OFE) and SAC until 2026-12-24, from one slow day's HalfCheetah run: plans twice too long.
EST_SPS = {
    "Intel(R) Xeon(R) Processor": ({"sac_ofe.py": 27, "td3_ofe.py": 27, "ppo_ofe.py": 200, "ml_sac.py": 60},
                                   {"sac_ofe.py": 90, "td3_ofe.py": 70, "ppo_ofe.py": 1000}),
    "AMD EPYC": ({"sac_ofe.py": 21, "td3_ofe.py": 21, "ppo_ofe.py": 145, "ml_sac.py": 47},
                 {"sac_ofe.py": 61, "td3_ofe.py": 47, "ppo_ofe.py": 300}),
}
EST_CPU = "Intel(R) Xeon(R) Processor"  # whose figures stand in for a CPU the table does not know


# A task's speed as a share of the table's (with an OFENet, without), where it is far from the small tasks' that the
# table holds. Humanoid-v4: throughput.py's learning steps beside one other one-thread run on the AMD EPYC
# (2026-12-25, 08:01, docs/results/speed/humanoid.json): SAC (OFE) with 8 layers 13.9 SPS, SAC 40.6, against the
# table's 21 and 61 (an earlier sitting's machine of the same name gave 11.0 and 35.4).
TASK_SPEED = {"Humanoid-v4": (13.9 / 21, 40.6 / 61)}


def estimated_sps(method: Method, cpu: str = EST_CPU, env_id: str = "") -> float:
    with_ofe, without = EST_SPS.get(cpu, EST_SPS[EST_CPU])
    raw = "--no-ofe" in method.flags or "--same-params" in method.flags
    share = TASK_SPEED.get(env_id, (1.0, 1.0))[raw]
    return (without if raw else with_ofe).get(method.script, with_ofe["sac_ofe.py"]) * share


# Every script's default --learning-starts (tests/test_benchmark.py compares them).
LEARNING_STARTS = 10_000


def random_steps(script: str, flags) -> int:
    """The steps of uniformly random actions a run begins with: its --learning-starts, except for PPO without an
    OFENet to pre-train, which has no random phase."""
    if script == "ppo_ofe.py" and any(f in flags for f in ("--no-ofe", "--same-params", "--no-aux")):
        return 0
    return flag_value(flags, "--learning-starts", LEARNING_STARTS)


def flag_value(flags, flag: str, default: int) -> int:
    """The last value given to a flag (the scripts' parser keeps the last), or the default."""
    flags = list(flags)
    at = [i for i, f in enumerate(flags[:-1]) if f == flag]
    return int(flags[at[-1] + 1]) if at else default


def checkpoint_bytes(script: str, flags, steps: int, obs_dim: int, act_dim: int) -> int:
    """A run's checkpoint once its replay is full, as the script's own checkpoint_bytes() estimates it (a test
    compares the two): 4 bytes per stored float of each transition, plus 64 MiB for networks and optimisers."""
    if script == "ppo_ofe.py":  # only the OFENet's replay of transitions is stored
        stored = not any(f in flags for f in ("--no-ofe", "--same-params", "--no-aux"))
        rows = min(flag_value(flags, "--ofe-buffer-size", 1_000_000), steps) if stored else 0
    else:
        rows = min(flag_value(flags, "--buffer-size", 1_000_000), steps)
    return rows * (2 * obs_dim + act_dim + 2) * 4 + 64 * 2**20
