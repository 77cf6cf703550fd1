"""The neural regressor of fitted Q iteration (notes §9.2.2, Algorithm 14 with "the neural
network weights phi"; Riedmiller 2005's neural fitted Q): an MLP ``Q_phi(s, .)`` refitted at
every iteration by ``epochs`` passes of minibatch Adam on ``(y - Q_phi(s, a))^2``, warm-started
from the previous iteration's weights. Use it with :func:`sdm_core.rl.fqi.fitted_q_iteration`.

Example:
    >>> from sdm_core.rl.spaces import ObsEncoding
    >>> regressor = MLPRegressor(ObsEncoding("one_hot", 3), n_actions=2, hidden_sizes=(8,))
    >>> regressor.predict(np.array([0, 2])).shape
    (2, 2)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from sdm_core.deep.common import torch_threads
from sdm_core.deep.networks import as_tensor, mlp
from sdm_core.learner import FloatArray, IntArray
from sdm_core.rl.spaces import ObsEncoding


class MLPRegressor:
    """``Q_phi(s, .)``: an MLP from encoded observations to one value per action."""

    def __init__(
        self,
        encoding: ObsEncoding,
        n_actions: int,
        hidden_sizes: Sequence[int] = (64, 64),
        epochs: int = 20,
        batch_size: int = 256,
        learning_rate: float = 1e-3,
        seed: int = 0,
    ) -> None:
        torch.manual_seed(seed)
        self.encoding, self.n_actions = encoding, n_actions
        self.epochs, self.batch_size = epochs, batch_size
        self.net = mlp([encoding.size, *hidden_sizes, n_actions], "relu", True, 1.0)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=learning_rate)
        self.rng = np.random.default_rng(seed)

    def fit(self, obs: NDArray[Any], actions: IntArray, targets: FloatArray) -> None:
        x = torch.from_numpy(self.encoding.encode(obs))
        a = torch.from_numpy(np.asarray(actions, dtype=np.int64))
        y = as_tensor(np.asarray(targets))
        n = len(y)
        with torch_threads(1):
            self._fit(x, a, y, n)

    def _fit(self, x: torch.Tensor, a: torch.Tensor, y: torch.Tensor, n: int) -> None:
        for _ in range(self.epochs):
            order = torch.from_numpy(self.rng.permutation(n))
            for first in range(0, n, self.batch_size):
                rows = order[first : first + self.batch_size]
                Q = self.net(x[rows]).gather(1, a[rows, None])[:, 0]
                loss = (y[rows] - Q).pow(2).mean()
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()

    def predict(self, obs: NDArray[Any]) -> FloatArray:
        with torch.no_grad():
            values = self.net(torch.from_numpy(self.encoding.encode(obs)))
        result: FloatArray = values.double().numpy()
        return result
