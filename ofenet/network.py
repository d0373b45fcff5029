"""The OFENet network: the block every script of this repository carries, as an importable module.

The text between the two marker lines is held identical to the scripts' copies by tests/test_ofenet_copies.py
(sac_ofe.py's copy is the reference): change it there and copy it here.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

# ======== OFENet: shared by every script, kept identical by tests/test_ofenet_copies.py ========
# Leaky ReLU with TensorFlow's default slope (tf.nn.leaky_relu), the release's framework; PyTorch's is 0.01.
ACTIVATIONS = {"swish": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "leaky_relu": lambda: nn.LeakyReLU(0.2),
               "selu": nn.SELU}


def ofe_linear(in_dim: int, out_dim: int) -> nn.Linear:
    # Keras' Dense initialisation (Glorot-uniform weights, zero bias), as in the authors' release.
    layer = nn.Linear(in_dim, out_dim)
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def ofe_norm(dim: int, batchnorm: bool) -> nn.Module:
    # Keras' BatchNormalization defaults, as in the authors' release: moving average 0.99, eps 1e-3.
    return nn.BatchNorm1d(dim, eps=1e-3, momentum=0.01) if batchnorm else nn.Identity()


class DenseNetLayer(nn.Module):
    """MLP-DenseNet layer (paper sec. 4.2): y = [act(BN(W x + b)), x], new units first."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        self.fc, self.bn, self.act = ofe_linear(in_dim, units), ofe_norm(units, batchnorm), ACTIVATIONS[activation]()
        self.out_dim = units + in_dim

    def forward(self, x):
        return torch.cat([self.act(self.bn(self.fc(x))), x], dim=-1)


class MLPLayer(nn.Module):
    """Plain layer (paper sec. 5.1): y = act(BN(W x + b))."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        self.fc, self.bn, self.act = ofe_linear(in_dim, units), ofe_norm(units, batchnorm), ACTIVATIONS[activation]()
        self.out_dim = units

    def forward(self, x):
        return self.act(self.bn(self.fc(x)))


class ResNetBlock(nn.Module):
    """MLP-ResNet block of two layers (paper sec. 5.1): y = act(BN(W2 act(BN(W1 x))) + x), x zero-padded."""

    def __init__(self, in_dim: int, units: int, activation: str, batchnorm: bool):
        super().__init__()
        if units < in_dim:
            raise ValueError(f"a ResNet block cannot narrow its input ({in_dim} -> {units})")
        self.fc1, self.bn1 = ofe_linear(in_dim, units), ofe_norm(units, batchnorm)
        self.fc2, self.bn2 = ofe_linear(units, units), ofe_norm(units, batchnorm)
        self.act, self.pad, self.out_dim = ACTIVATIONS[activation](), units - in_dim, units

    def forward(self, x):
        h = self.bn2(self.fc2(self.act(self.bn1(self.fc1(x)))))
        return self.act(h + F.pad(x, (0, self.pad)))


def ofe_branch(in_dim: int, num_layers: int, total_units: int, activation: str, block: str, batchnorm: bool):
    """One branch (phi_o or phi_oa): its output is `total_units` wider than its input, whatever the block."""
    if block == "densenet":  # num_layers layers of total_units / num_layers new units each
        widths, layer = [total_units // num_layers] * num_layers, DenseNetLayer
    elif block == "mlp":  # every layer as wide as the DenseNet's output
        widths, layer = [in_dim + total_units] * num_layers, MLPLayer
    else:  # resnet: num_layers / 2 blocks of two layers, as wide as the DenseNet's output
        widths, layer = [in_dim + total_units] * (num_layers // 2), ResNetBlock
    layers = []
    for width in widths:
        layers.append(layer(in_dim, width, activation, batchnorm))
        in_dim = layers[-1].out_dim
    return nn.Sequential(*layers), in_dim


class OFENet(nn.Module):
    """Online Feature Extractor Network (Ota et al., ICML 2020). Needs nothing but torch.

    z_o = phi_o(o) and z_oa = phi_oa([z_o, a]) are each `total_units` wider than their inputs;
    f_pred, one linear layer, predicts the first `target_dim` entries of the next observation from
    z_oa (from z_o with action_branch=False). Train it with aux_loss alone, in train() mode; compute
    every feature the agent sees in eval() mode, so that BatchNorm uses its running statistics.
    It is built in eval() mode. target_dim=0 builds no f_pred (the no-aux ablation).
    """

    def __init__(self, obs_dim: int, act_dim: int, target_dim: int | None = None, num_layers: int = 6,
                 total_units: int = 240, activation: str = "swish", block: str = "densenet",
                 batchnorm: bool = True, action_branch: bool = True):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, not {activation!r}")
        if block not in ("densenet", "mlp", "resnet"):
            raise ValueError(f"block must be densenet, mlp or resnet, not {block!r}")
        # sizes are ints (numpy's too): 2.0 layers or 0 inputs would build a network that fails, or trains, later
        for name, value, least in (("obs_dim", obs_dim, 1), ("act_dim", act_dim, 1 if action_branch else 0),
                                   ("num_layers", num_layers, 1), ("total_units", total_units, 1),
                                   ("target_dim", 0 if target_dim is None else target_dim, 0)):
            if isinstance(value, bool) or not hasattr(value, "__index__") or value < least:
                raise ValueError(f"{name} must be an int of at least {least}, not {value!r}")
        if block == "densenet" and total_units % num_layers:
            raise ValueError(f"total_units ({total_units}) must be divisible by num_layers ({num_layers})")
        if block == "resnet" and num_layers % 2:
            raise ValueError(f"a ResNet needs an even num_layers (two per block), not {num_layers}")
        target_dim = obs_dim if target_dim is None else target_dim
        self.obs_dim, self.act_dim = obs_dim, act_dim
        if not 0 <= target_dim <= obs_dim:
            raise ValueError(f"target_dim ({target_dim}) must lie in [0, obs_dim={obs_dim}]")
        config = (num_layers, total_units, activation, block, batchnorm)
        self.phi_o, self.dim_z_o = ofe_branch(obs_dim, *config)
        self.phi_oa, self.dim_z_oa = ofe_branch(self.dim_z_o + act_dim, *config) if action_branch else (None, None)
        self.target_dim = target_dim
        self.f_pred = ofe_linear(self.dim_z_oa or self.dim_z_o, target_dim) if target_dim else None
        self.eval()

    def encode_obs(self, obs):
        if obs.shape[-1] != self.obs_dim:  # torch's own error names neither the OFENet nor the width it needs
            raise ValueError(f"the OFENet takes observations of {self.obs_dim} entries, not {obs.shape[-1]}")
        return self.phi_o(obs)

    def encode_action(self, z_o, act):
        """z_oa from an already computed z_o."""
        if act.shape[-1] != self.act_dim:
            raise ValueError(f"the OFENet takes actions of {self.act_dim} entries, not {act.shape[-1]}")
        return self.phi_oa(torch.cat([z_o, act], dim=-1))

    def encode_obs_action(self, obs, act):
        return self.encode_action(self.encode_obs(obs), act)

    def predict(self, obs, act=None):
        """f_pred's estimate of the next observation's first target_dim entries."""
        z = self.encode_obs(obs) if self.phi_oa is None else self.encode_obs_action(obs, act)
        return self.f_pred(z)

    def aux_loss(self, obs, act, next_obs):
        """Mean squared error of the prediction (paper eq. 1); act is ignored without an action branch."""
        return F.mse_loss(self.predict(obs, act), next_obs[..., : self.target_dim])
# ======== end of the shared OFENet block ========
