"""Training steps of small dense networks with hand-written gradients, bit for bit what autograd and Adam give.

MAPD's CVAE and SePS's VAE are MLPs of a few 32- or 64-unit layers trained on minibatches of 128 for thousands of Adam
steps. At that size a step's time is mostly per-operation overhead: of a CVAE step's 0.77 ms the forward pass took
0.18 and Adam's step 0.06, the rest autograd's backward (timed by hand; ``benchmarks/vae_step_cost.py`` times whole
steps both ways). This module computes the same gradients with the same kernels, without autograd, and steps the
optimizer's own state with the kernels ``torch.optim.Adam`` would call:

- :class:`DenseLayers` runs an ``nn.Sequential`` of ``Linear`` layers with ReLUs between them forward, keeping each
  layer's input, and backward with the formulas of autograd's ``addmm`` and ReLU nodes (``grad @ W``,
  ``gradᵀ @ input``, ``grad.sum(0)``, ``threshold_backward``), so every gradient comes from the same kernel call on
  the same operands.
- :func:`gaussian_kl_backward` is the backward of the reparameterised sample ``z = μ + exp(½ log σ²) ε`` and of
  ``KL(N(μ, σ²) ‖ N(0, I))``, summing the gradients that reach ``μ`` and ``log σ²`` in the order autograd's engine
  sums them (a float sum of three terms depends on its order).
- :class:`AdamStep` steps a ``torch.optim.Adam`` (fused, or foreach) from a list of gradients: the fused kernel in one
  call, or the foreach arithmetic of ``torch.optim.adam``, on the optimizer's state.

That the results are identical is checked, not assumed: ``tests/test_dense_grad.py`` compares gradients and whole
training runs with autograd and ``optimizer.step()`` bit for bit, and :class:`AdamStep` falls back to
``optimizer.step()`` for any setting it does not reproduce.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

#: ReLU's backward, as autograd's ReLU node calls it (the overload itself: no overload resolution per call)
_THRESHOLD_BACKWARD = torch.ops.aten.threshold_backward.default


@dataclass(frozen=True)
class DenseLayers:
    """The ``Linear`` layers of an ``nn.Sequential`` that alternates ``Linear`` and ``ReLU`` and ends with a ``Linear``.

    :param linears: the layers, input first.
    """

    linears: tuple[nn.Linear, ...]

    @classmethod
    def of(cls, sequential: nn.Sequential) -> DenseLayers:
        """:raises TypeError: if ``sequential`` is not ``Linear, ReLU, Linear, ..., Linear``."""
        modules = list(sequential)
        kinds = [type(module) for module in modules]
        expected = [nn.Linear if index % 2 == 0 else nn.ReLU for index in range(len(modules))]
        if not modules or kinds != expected or len(modules) % 2 == 0:
            names = [kind.__name__ for kind in kinds]
            raise TypeError(f"expected Linear, ReLU, Linear, ..., Linear with biases; got {names}")
        linears = tuple(modules[0::2])
        if any(layer.bias is None for layer in linears):
            raise TypeError("expected Linear layers with biases")
        return cls(linears)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """
        :param x: inputs ``[B, in]``.
        :return: the input of every layer and the output: ``[x [B, in], h1 [B, H1], ..., out [B, out]]``.
        """
        trace = [x]
        last = len(self.linears) - 1
        for index, layer in enumerate(self.linears):
            out = torch.addmm(layer.bias, trace[-1], layer.weight.t())  # [B, out_l]: F.linear's addmm
            trace.append(out if index == last else torch.relu(out))
        return trace

    def backward(
        self, grad_out: torch.Tensor, trace: Sequence[torch.Tensor], input_grad: bool
    ) -> tuple[torch.Tensor | None, list[torch.Tensor]]:
        """Gradients of a loss with gradient ``grad_out [B, out]`` at the output of :meth:`forward`'s ``trace``.

        :param input_grad: also return the gradient at the input (``None`` otherwise, as autograd skips it when the
            input needs no gradient).
        :return: gradient at the input ``[B, in]`` (or ``None``) and the parameters' gradients, weight and bias of each
            layer, input first: the order of ``sequential.parameters()``.
        """
        grads: list[torch.Tensor] = []
        grad = grad_out  # [B, out_l]
        for index in range(len(self.linears) - 1, -1, -1):
            layer, inputs = self.linears[index], trace[index]  # inputs [B, in_l]
            # addmm's backward for mat2 = Wᵀ (column-major): (gradᵀ @ mat1)ᵀ, transposed back by Wᵀ's backward
            weight_grad = grad.t().mm(inputs)  # [out_l, in_l]
            bias_grad = grad.sum(0)  # [out_l]: the broadcast bias summed back to its shape
            grads.append(bias_grad)
            grads.append(weight_grad)
            if index == 0 and not input_grad:
                return None, grads[::-1]
            grad = grad.mm(layer.weight)  # [B, in_l]: mat1's backward, grad @ (Wᵀ)ᵀ
            if index > 0:
                grad = _THRESHOLD_BACKWARD(grad, inputs, 0)  # ReLU's backward on its output
        return grad, grads[::-1]


@dataclass(frozen=True)
class MeanLossGrads:
    """The constant gradients of ``loss = mean(‖out - target‖² + kl_weight · kl)`` over ``B`` rows, as 0-dim tensors.

    Autograd's values are ``g = 1 / B`` at each row (the mean's backward), then ``g · (2 (out - target))`` at ``out``
    and ``(g · kl_weight) · -0.5`` at the KL term's inner sum. Both products with 2 are exact, so ``(2 g) · (out -
    target)`` and ``-(2 s) · μ`` round exactly as autograd's ``g · (2 (out - target))`` and ``(-s) · (2 μ)`` do.

    :param recon: ``2 g``, the factor of ``out - target``.
    :param kl_sum: ``s = (g · kl_weight) · -0.5``, the gradient at each entry of the KL's inner sum.
    :param neg_kl_sum: ``-s``.
    :param kl_mu: ``-2 s``, the factor of ``μ`` in the gradient of ``-μ²``.
    """

    recon: torch.Tensor
    kl_sum: torch.Tensor
    neg_kl_sum: torch.Tensor
    kl_mu: torch.Tensor

    @classmethod
    def of(cls, rows: int, kl_weight: float) -> MeanLossGrads:
        mean = torch.ones(()).expand(rows) / rows  # [B]: the mean's backward, as autograd computes it
        kl_sum = (mean * kl_weight) * -0.5  # [B]
        return cls(recon=mean[0] * 2.0, kl_sum=kl_sum[0], neg_kl_sum=-kl_sum[0], kl_mu=-kl_sum[0] * 2.0)


def gaussian_kl_backward(
    grad_z: torch.Tensor,
    constants: MeanLossGrads,
    mu: torch.Tensor,
    std: torch.Tensor,
    var: torch.Tensor,
    noise: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Backward of ``z = μ + std ε`` with ``std = exp(0.5 log σ²)`` and of
    ``kl = -0.5 Σ (1 + log σ² - μ² - exp(log σ²))``, as :func:`sb3_mapd.mapd.cvae.kl_to_standard_normal` computes it.

    :param grad_z: gradient at ``z`` ``[B, Z]``.
    :param constants: the loss's constant gradients (the KL term's weight and the mean over ``B`` rows).
    :param mu: ``μ`` ``[B, Z]``.
    :param std: ``exp(0.5 log σ²)`` ``[B, Z]``.
    :param var: ``exp(log σ²)`` ``[B, Z]`` (the KL term's own ``exp``).
    :param noise: ``ε`` ``[B, Z]``.
    :return: gradients at ``μ`` and at ``log σ²`` ``[B, Z]`` each.
    """
    # the KL term's nodes were created last, so autograd runs them first: exp, then μ², then 1 + log σ²
    grad_log_var = constants.neg_kl_sum * var  # [B, Z]
    grad_mu = constants.kl_mu * mu  # [B, Z]
    grad_log_var = grad_log_var + constants.kl_sum
    # then the sample's: μ directly, log σ² through std
    grad_mu = grad_mu + grad_z
    grad_log_var = grad_log_var + ((grad_z * noise) * std) * 0.5
    return grad_mu, grad_log_var


class AdamStep:
    """``optimizer.step()`` of a ``torch.optim.Adam`` from gradients given as a list, without ``.grad``.

    After the optimizer's first step (taken by ``optimizer.step()`` itself, which builds the state), a fused Adam is
    stepped by one call of its kernel and a foreach Adam by the arithmetic of ``torch.optim.adam``'s foreach path.
    Any other setting (AMSGrad, weight decay, maximize, capturable or differentiable, several parameter groups, a
    tensor learning rate, a parameter off the CPU or a dtype other than float32) is always stepped by
    ``optimizer.step()``.

    :param optimizer: the optimizer, over the parameters whose gradients :meth:`step` receives, in the order of its
        parameter groups.
    """

    def __init__(self, optimizer: torch.optim.Adam):
        self.optimizer = optimizer
        self.params: list[torch.Tensor] = [p for param_group in optimizer.param_groups for p in param_group["params"]]
        group = optimizer.param_groups[0] if len(optimizer.param_groups) == 1 else {}
        self.kind: str | None = None
        if (
            type(optimizer) is torch.optim.Adam
            and group
            and not group["amsgrad"]
            and group["weight_decay"] == 0
            and not group["maximize"]
            and not group["capturable"]
            and not group["differentiable"]
            and not group.get("decoupled_weight_decay", False)
            and isinstance(group["lr"], float)
            and all(isinstance(beta, float) for beta in group["betas"])
            and all(p.device.type == "cpu" and p.dtype == torch.float32 for p in self.params)
        ):
            self.kind = "fused" if group["fused"] else "foreach" if group["foreach"] else None
        self._state: tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]] | None = None

    def step_by_optimizer(self, grads: Sequence[torch.Tensor]) -> None:
        """``optimizer.step()`` itself with ``grads`` as the parameters' ``.grad`` (released afterwards)."""
        for parameter, grad in zip(self.params, grads, strict=True):
            parameter.grad = grad
        self.optimizer.step()
        for parameter in self.params:
            parameter.grad = None

    def step(self, grads: Sequence[torch.Tensor]) -> None:
        """Step the parameters with ``grads`` (one per parameter, in order)."""
        if self.kind is None or self._state is None:
            self.step_by_optimizer(grads)
            if self.kind is not None:
                states = [self.optimizer.state[p] for p in self.params]
                self._state = ([s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states], [s["step"] for s in states])
            return
        group = self.optimizer.param_groups[0]
        lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
        exp_avgs, exp_avg_sqs, steps = self._state
        grads = list(grads)
        with torch.no_grad():
            if self.kind == "fused":
                torch._foreach_add_(steps, 1)
                torch._fused_adam_(
                    self.params,
                    grads,
                    exp_avgs,
                    exp_avg_sqs,
                    [],
                    steps,
                    amsgrad=False,
                    lr=lr,
                    beta1=beta1,
                    beta2=beta2,
                    weight_decay=0.0,
                    eps=eps,
                    maximize=False,
                    grad_scale=None,
                    found_inf=None,
                )
                return
            torch._foreach_add_(steps, torch.tensor(1.0), alpha=1.0)
            torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
            count = steps[0].item()  # every parameter has taken every step
            step_size = [(lr / (1 - beta1**count)) * -1] * len(steps)
            bias_correction2_sqrt = [(1 - beta2**count) ** 0.5] * len(steps)
            denominators = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denominators, bias_correction2_sqrt)
            torch._foreach_add_(denominators, eps)
            torch._foreach_addcdiv_(self.params, exp_avgs, denominators, step_size)
