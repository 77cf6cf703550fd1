"""The natural gradient of notes §4.6.2: ``F^{-1} grad J`` by conjugate gradient with
Fisher-vector products, and the step size that puts the update on the KL constraint.

The Fisher matrix ``F(theta)`` is the Hessian of ``E_s D_KL(pi_old(. | s) || pi_theta(. | s))`` at
``theta = theta_old`` (notes §4.6.2, "Connection to KL divergence"), so ``F v`` costs two
backward passes and ``F`` is never formed (Schulman et al. 2015b, Appendix C). Conjugate gradient
(Hestenes and Stiefel 1952) solves ``F x = g`` with products alone; ``damping * v`` is added to
each product (``F + damping I``) to keep the solve stable when ``F`` is near-singular.

With ``x = F^{-1} g``, the largest step along ``x`` with ``(1/2) d^T F d <= epsilon`` is
``beta = sqrt(2 epsilon / (g^T F^{-1} g))`` (the ``beta*`` of §4.6.2 with ``lambda = 1``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

VectorProduct = Callable[[Tensor], Tensor]


def flat(tensors: Sequence[Tensor]) -> Tensor:
    return torch.cat([t.reshape(-1) for t in tensors])


def flat_grad(
    y: Tensor,
    params: Sequence[Tensor],
    create_graph: bool = False,
    retain_graph: bool | None = None,
) -> Tensor:
    """``d y / d params`` as one flat vector (zeros for parameters ``y`` does not use)."""
    grads = torch.autograd.grad(
        y, params, create_graph=create_graph, retain_graph=retain_graph, allow_unused=True
    )
    return flat(
        [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params, strict=True)]
    )


def set_flat(params: Sequence[Tensor], vector: Tensor) -> None:
    """Write ``vector`` into ``params`` in place (NumPy views of them stay valid)."""
    offset = 0
    with torch.no_grad():
        for p in params:
            p.copy_(vector[offset : offset + p.numel()].view_as(p))
            offset += p.numel()


def fisher_vector_product(kl: Tensor, params: Sequence[Tensor], damping: float) -> VectorProduct:
    """``v -> (F + damping I) v`` with ``F`` the Hessian of the mean KL ``kl`` (a scalar built
    from ``params``, zero at the current parameters)."""
    grad_kl = flat_grad(kl, params, create_graph=True)

    def product(v: Tensor) -> Tensor:
        return flat_grad(grad_kl @ v, params, retain_graph=True) + damping * v

    return product


def conjugate_gradient(
    A: VectorProduct, b: Tensor, iterations: int = 10, tolerance: float = 1e-10
) -> Tensor:
    """``x`` with ``A x = b`` for symmetric positive (semi)definite ``A`` given by products,
    starting from ``x = 0``; stops after ``iterations`` or when ``|r|^2 <= tolerance``."""
    x = torch.zeros_like(b)
    r = b.clone()  # the residual b - A x
    p = b.clone()  # the search direction
    r_r = r @ r
    for _ in range(iterations):
        if r_r <= tolerance:
            break
        Ap = A(p)
        alpha = r_r / (p @ Ap)
        x += alpha * p
        r -= alpha * Ap
        r_r_next = r @ r
        p = r + (r_r_next / r_r) * p
        r_r = r_r_next
    return x


@dataclass(frozen=True)
class NaturalStep:
    """The natural direction ``x ~ F^{-1} g``, the step size ``beta`` that puts
    ``(1/2) (beta x)^T F (beta x)`` at ``max_kl``, and ``g^T (beta x)``, the first-order gain."""

    direction: Tensor
    beta: float
    expected_improvement: float

    @property
    def full_step(self) -> Tensor:
        return self.beta * self.direction


def natural_step(
    g: Tensor, fvp: VectorProduct, max_kl: float, cg_iterations: int = 10
) -> NaturalStep:
    """Notes §4.6.2: ``d* = F^{-1} g`` (by CG) scaled by ``beta* = sqrt(2 eps / g^T F^{-1} g)``.

    ``g^T F^{-1} g`` is taken as ``x^T F x``, which equals it at the exact solution and stays
    positive when CG stops early."""
    x = conjugate_gradient(fvp, g, cg_iterations)
    x_F_x = float(x @ fvp(x))
    if not x_F_x > 0.0 or not math.isfinite(x_F_x):
        return NaturalStep(direction=torch.zeros_like(g), beta=0.0, expected_improvement=0.0)
    beta = math.sqrt(2.0 * max_kl / x_F_x)
    return NaturalStep(direction=x, beta=beta, expected_improvement=beta * float(g @ x))
