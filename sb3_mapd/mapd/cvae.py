"""Conditional VAE that learns the latent representation ``p_i(z|o) = f_φ[z | π_i(a|o), o]`` of agents' decisions.

Encoder ``f_φ``: ``[π(a|o), o] → hidden → (μ, log σ²)`` of a diagonal Gaussian over ``z``.
Decoder ``g_ω``: ``[z, o] → hidden → hidden → target``; the target is ``π(a|o)`` for MAPD (§3.2) or a customized
feature ``c`` for customized MAPD (§4). The loss (Eq. MAPD-loss / the ELBO of §4) per sample is

.. math::

    \\mathcal{L} = D_\\Pi\\left(g_\\omega(z, o), \\text{target}\\right)
        + \\beta \\, D_{KL}\\left(\\mathcal{N}(\\mu, \\sigma^2) \\,\\|\\, \\mathcal{N}(0, I)\\right),
    \\quad z = \\mu + \\sigma \\epsilon

with ``β = kl_weight`` and the reconstruction term ``D_Π`` one of

* ``"mse"``: squared error summed over target entries, decoder output used as is (works for any target);
* ``"kl"``: ``KL(target ‖ softmax(output))`` for probability targets;
* ``"wasserstein"``: 1-D W1 between ``softmax(output)`` and the target over the *ordered action indices*,
  ``Σ_k |CDF_out(k) − CDF_target(k)|`` with cumulative sums, for probability targets.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from sb3_mapd.common.validation import checked_float, checked_int
from sb3_mapd.mapd.tensors import as_tensor, check_finite, validate_probabilities

#: Reconstruction losses accepted by :class:`CVAEConfig`.
RECONSTRUCTIONS = ("mse", "kl", "wasserstein")

#: ``log σ²`` is clamped to this range so ``σ`` stays positive and finite in float32.
LOG_VAR_RANGE = (-20.0, 10.0)

#: Default training length in Adam steps. The scale of MAPD distances follows the number of CVAE gradient steps
#: (docs/lab_notebook.md, "MAPD distance scale"); a fixed step budget makes it independent of the number of agents, the
#: window and the pooled-set size, and keeps one measurement's cost flat in ``N``.
DEFAULT_STEPS = 1500


@dataclass
class CVAEConfig:
    """Hyper-parameters of the conditional VAE (defaults follow the paper's reference implementation).

    :param latent_dim: size ``Z`` of the latent Gaussian
    :param hidden_dim: width of the hidden layers
    :param decoder_hidden_layers: number of hidden layers of the decoder (the encoder has one)
    :param kl_weight: weight ``β`` of the KL prior-matching term
    :param lr: Adam learning rate
    :param batch_size: minibatch size
    :param steps: training length in Adam steps (minibatches), whatever the amount of data; the default when
        neither ``steps`` nor ``epochs`` is given is :data:`DEFAULT_STEPS`
    :param epochs: training length in passes over the data instead (the reference implementation's 10); the number
        of steps then grows with the data (``epochs * ceil(T / batch_size)``) and so does the distance scale.
        Give ``steps`` or ``epochs``, not both.
    :param reconstruction: ``"mse"``, ``"kl"`` or ``"wasserstein"`` (the last two need probability targets)
    :param seed: seed of the initial weights, the minibatch order and the reparameterisation noise
    :param device: torch device to train on
    """

    latent_dim: int = 10
    hidden_dim: int = 32
    decoder_hidden_layers: int = 2
    kl_weight: float = 0.01
    lr: float = 3e-4
    batch_size: int = 128
    steps: int | None = None
    epochs: int | None = None
    reconstruction: str = "mse"
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.reconstruction not in RECONSTRUCTIONS:
            raise ValueError(f"Unknown reconstruction {self.reconstruction!r}; choose one of {list(RECONSTRUCTIONS)}")
        if self.steps is not None and self.epochs is not None:
            raise ValueError(
                f"CVAEConfig: give steps ({self.steps!r}) or epochs ({self.epochs!r}), not both: "
                "they set the same training length"
            )
        if self.steps is None and self.epochs is None:
            self.steps = DEFAULT_STEPS
        for name in ("latent_dim", "hidden_dim", "decoder_hidden_layers", "batch_size", "steps", "epochs"):
            value = getattr(self, name)
            if value is None and name in ("steps", "epochs"):
                continue
            setattr(self, name, checked_int(f"CVAEConfig.{name}", value))
        for name, positive in (("lr", True), ("kl_weight", False)):
            value = getattr(self, name)
            try:
                setattr(self, name, checked_float(f"CVAEConfig.{name}", value, 0.0, exclusive_minimum=positive))
            except ValueError:
                expected = "positive" if positive else "non-negative"
                raise ValueError(f"CVAEConfig.{name} must be {expected} and finite, got {value!r}") from None

    def to_dict(self) -> dict:
        """:return: the configuration as a plain dictionary"""
        return asdict(self)


class ConditionalVAE(nn.Module):
    """Encoder ``[features, obs] → (μ, log σ²)`` and decoder ``[z, obs] → target``.

    :param feature_dim: size ``P`` of the encoder's policy features ``π(a|o)``
    :param obs_dim: size ``D`` of the observation condition
    :param target_dim: size ``C`` of the reconstruction target
    :param latent_dim: size ``Z`` of the latent Gaussian
    :param hidden_dim: width of the hidden layers
    :param decoder_hidden_layers: number of decoder hidden layers
    """

    def __init__(
        self,
        feature_dim: int,
        obs_dim: int,
        target_dim: int,
        latent_dim: int = 10,
        hidden_dim: int = 32,
        decoder_hidden_layers: int = 2,
    ) -> None:
        super().__init__()
        self.feature_dim = feature_dim
        self.obs_dim = obs_dim
        self.target_dim = target_dim
        self.latent_dim = latent_dim
        self.encoder = nn.Sequential(
            nn.Linear(feature_dim + obs_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, 2 * latent_dim),
        )
        layers: list[nn.Module] = [nn.Linear(latent_dim + obs_dim, hidden_dim), nn.ReLU()]
        for _ in range(decoder_hidden_layers - 1):
            layers += [nn.Linear(hidden_dim, hidden_dim), nn.ReLU()]
        layers.append(nn.Linear(hidden_dim, target_dim))
        self.decoder = nn.Sequential(*layers)

    def encode(self, features: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior parameters of ``z``.

        :param features: policy features ``[..., P]``
        :param obs: observations ``[..., D]``
        :return: ``(mu [..., Z], log_var [..., Z])``
        """
        out = self.encoder(torch.cat([features, obs], dim=-1))  # [..., 2Z]
        mu, log_var = out.split(self.latent_dim, dim=-1)  # [..., Z] each
        return mu, log_var.clamp(*LOG_VAR_RANGE)

    def latent(self, features: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Deterministic latent Gaussian used for distances.

        :param features: policy features ``[..., P]``
        :param obs: observations ``[..., D]``
        :return: ``(mu [..., Z], std [..., Z])`` with ``std = exp(½ log σ²) > 0``
        """
        mu, log_var = self.encode(features, obs)  # [..., Z]
        return mu, torch.exp(0.5 * log_var)

    def decode(self, z: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Reconstruct the target from a latent sample and the observation.

        :param z: latent samples ``[..., Z]``
        :param obs: observations ``[..., D]``
        :return: decoder output ``[..., C]`` (linear; no softmax)
        """
        return self.decoder(torch.cat([z, obs], dim=-1))

    def forward(
        self, features: torch.Tensor, obs: torch.Tensor, noise: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Encode, sample ``z = μ + σ ε`` and decode.

        :param features: policy features ``[B, P]``
        :param obs: observations ``[B, D]``
        :param noise: standard normal ``ε [B, Z]``; drawn from the global generator if omitted
        :return: ``(reconstruction [B, C], mu [B, Z], log_var [B, Z])``
        """
        mu, log_var = self.encode(features, obs)  # [B, Z]
        if noise is None:
            noise = torch.randn_like(mu)
        z = mu + torch.exp(0.5 * log_var) * noise  # [B, Z]
        return self.decode(z, obs), mu, log_var


def reconstruction_loss(output: torch.Tensor, target: torch.Tensor, kind: str = "mse") -> torch.Tensor:
    """Per-sample reconstruction term ``D_Π``.

    :param output: decoder output ``[B, C]``
    :param target: target ``[B, C]`` (probabilities for ``"kl"`` and ``"wasserstein"``)
    :param kind: ``"mse"``, ``"kl"`` or ``"wasserstein"``
    :return: losses ``[B]``
    """
    if kind == "mse":
        return ((output - target) ** 2).sum(-1)  # [B]
    if kind == "kl":
        log_q = F.log_softmax(output, dim=-1)  # [B, C]
        return (torch.xlogy(target, target) - target * log_q).sum(-1)  # [B]
    if kind == "wasserstein":
        cdf_out = torch.cumsum(F.softmax(output, dim=-1), dim=-1)  # [B, C]
        cdf_target = torch.cumsum(target, dim=-1)  # [B, C]
        return (cdf_out - cdf_target).abs().sum(-1)  # [B]
    raise ValueError(f"Unknown reconstruction {kind!r}; choose one of {list(RECONSTRUCTIONS)}")


def kl_to_standard_normal(mu: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """Per-sample ``KL(N(μ, σ²) ‖ N(0, I))``.

    :param mu: means ``[B, Z]``
    :param log_var: log variances ``[B, Z]``
    :return: divergences ``[B]``
    """
    return -0.5 * (1.0 + log_var - mu**2 - log_var.exp()).sum(-1)  # [B]


def _validate_training_data(encoder_inputs: torch.Tensor, obs: torch.Tensor, targets: torch.Tensor, kind: str) -> None:
    for name, x in (("encoder_inputs", encoder_inputs), ("obs", obs), ("targets", targets)):
        if x.dim() != 2:
            raise ValueError(f"{name} must have shape [T, K], got {tuple(x.shape)}")
        check_finite(x, name)
    n = encoder_inputs.shape[0]
    if n == 0:
        raise ValueError("Cannot fit the CVAE on 0 samples")
    if obs.shape[0] != n or targets.shape[0] != n:
        raise ValueError(f"Sample counts differ: encoder_inputs {n}, obs {obs.shape[0]}, targets {targets.shape[0]}")
    if kind in ("kl", "wasserstein"):
        validate_probabilities(targets, name=f"targets for reconstruction={kind!r}")


def _minibatch_loss(
    model: ConditionalVAE,
    features: torch.Tensor,
    obs: torch.Tensor,
    targets: torch.Tensor,
    noise: torch.Tensor,
    config: CVAEConfig,
) -> torch.Tensor:
    """:return: one minibatch's mean loss, reconstruction plus ``kl_weight`` times the KL term (a scalar)."""
    recon, mu, log_var = model(features, obs, noise)  # [B, C], [B, Z], [B, Z]
    per_sample = reconstruction_loss(recon, targets, config.reconstruction)  # [B]
    per_sample = per_sample + config.kl_weight * kl_to_standard_normal(mu, log_var)  # [B]
    return per_sample.mean()


def fit_cvae(
    encoder_inputs: torch.Tensor,
    obs: torch.Tensor,
    targets: torch.Tensor,
    config: CVAEConfig | None = None,
) -> tuple[ConditionalVAE, list[float]]:
    """Train a :class:`ConditionalVAE` with Adam on shuffled minibatches, for ``config.steps`` Adam steps (passes over
    reshuffled data, the last one cut short) or ``config.epochs`` full passes.

    The run is deterministic given ``config.seed`` (initial weights, minibatch order and noise all derive from it)
    and leaves the global torch RNG untouched.

    :param encoder_inputs: policy features ``[T, P]``
    :param obs: observation conditions ``[T, D]``
    :param targets: reconstruction targets ``[T, C]``
    :param config: hyper-parameters; defaults to :class:`CVAEConfig()`
    :return: the trained model (in eval mode) and the mean per-sample loss of every pass (the last one may be partial)
    :raises ValueError: on empty or non-finite data, mismatched sample counts, or non-probability targets for the
        ``"kl"`` / ``"wasserstein"`` reconstructions
    """
    config = config or CVAEConfig()
    device = torch.device(config.device)
    x = as_tensor(encoder_inputs, "encoder_inputs").to(device)  # [T, P]
    o = as_tensor(obs, "obs").to(device)  # [T, D]
    y = as_tensor(targets, "targets").to(device)  # [T, C]
    _validate_training_data(x, o, y, config.reconstruction)
    n_samples = x.shape[0]

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = ConditionalVAE(
            x.shape[1], o.shape[1], y.shape[1], config.latent_dim, config.hidden_dim, config.decoder_hidden_layers
        ).to(device)
    generator = torch.Generator().manual_seed(config.seed)
    # the fused kernel: one call per step for all parameters of this small network
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, fused=device.type in ("cpu", "cuda"))

    batches_per_pass = -(-n_samples // config.batch_size)
    total_steps = config.steps if config.steps is not None else config.epochs * batches_per_pass
    history: list[float] = []
    model.train()
    step = 0
    while step < total_steps:
        order = torch.randperm(n_samples, generator=generator).to(device)  # [T]
        # the pass's order gathered once; each minibatch is a slice of it (the same rows as gathering per batch)
        x_pass, o_pass, y_pass = x[order], o[order], y[order]  # [T, P], [T, D], [T, C]
        epoch_loss, seen = torch.zeros((), device=device), 0
        for start in range(0, n_samples, config.batch_size):
            if step == total_steps:
                break
            step += 1
            end = start + config.batch_size
            x_b, o_b, y_b = x_pass[start:end], o_pass[start:end], y_pass[start:end]  # [B, P], [B, D], [B, C]
            noise = torch.randn(x_b.shape[0], config.latent_dim, generator=generator).to(device)  # [B, Z]
            loss = _minibatch_loss(model, x_b, o_b, y_b, noise, config)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            epoch_loss += loss.detach() * x_b.shape[0]
            seen += x_b.shape[0]
        history.append(epoch_loss.item() / seen)
    model.eval()
    return model, history
