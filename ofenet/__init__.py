"""OFENet (Ota et al., ICML 2020) as a package: the network, and (ofenet.sb3) SAC and TD3 for Stable-Baselines3.

    from ofenet import OFENet, default_target_dim
    from ofenet.sb3 import OFESAC, OFETD3          # pip install -e ".[sb3]"

ofenet.OFENet is the same block as the one in sac_ofe.py, td3_ofe.py, ppo_ofe.py and arch_search.py.
"""

from ofenet.network import ACTIVATIONS, OFENet

__all__ = ["ACTIVATIONS", "OFENet", "default_target_dim"]


def default_target_dim(env) -> int:
    """How many leading entries of the next observation f_pred predicts: all but the trailing external contact
    forces, which the reference does not predict (the scripts' rule). env: a Gymnasium env, or a Stable-Baselines3
    VecEnv (its first env is read through its wrappers)."""
    get_attr, has_attr = getattr(env, "get_attr", None), getattr(env, "has_attr", None)

    def attr(name):
        if get_attr is None:
            return getattr(env.unwrapped, name, None)
        # Ask first: a SubprocVecEnv's worker dies on get_attr of a missing attribute (an EOFError out here)
        if has_attr is not None and not has_attr(name):
            return None
        try:
            return get_attr(name, [0])[0]
        except AttributeError:
            return None

    obs_dim, spec = env.observation_space.shape[0], attr("spec")
    contact = (attr("observation_structure") or {}).get("cfrc_ext", 0)  # v5 tasks describe their layout
    name, version = (spec.name, spec.version) if spec is not None else (None, None)
    if name == "Ant" and version == 4 and attr("_use_contact_forces"):
        contact = 84
    if name == "Humanoid" and version == 4:
        contact = 84
    return obs_dim - contact
