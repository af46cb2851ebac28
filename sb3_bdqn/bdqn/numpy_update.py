"""
A hand-written gradient step of the residual ``Q^R`` in NumPy, for small MLP residuals on the CPU.

With cached targets a BDQN gradient step trains only the residual, typically one hidden layer of a few dozen units.
At that size PyTorch's per-operation overhead (autograd's graph, the backward engine, the optimizer's Python
wrappers: several microseconds per operation) costs far more than the arithmetic, so this module computes the
same step with NumPy on the same memory:

- forward through ``Linear`` / ``ReLU`` / ``Tanh`` layers, with an optional ``LayerNorm`` after each hidden
  ``Linear`` (``policy_kwargs=dict(layer_norm=True)``), keeping the activations;
- the gradient of the (importance-weighted) Huber or squared-error loss of ``Q^R(s, a)`` against the Bellman
  residual, back-propagated by hand (``dW = delta^T h``, ``db = sum delta``, ``delta_in = delta W * act'``; through
  a ``LayerNorm`` ``y = g * xhat + b``, ``xhat = (z - mean) * rstd``: ``dg = sum delta * xhat``, ``db = sum delta``,
  ``delta_z = rstd * (d - mean(d) - xhat * mean(d * xhat))`` with ``d = delta * g``, means over the units);
- optional clipping of the joint gradient norm (as :func:`sb3_bdqn.bdqn.residual_step.clip_grad_norm`);
- PyTorch's Adam update (``amsgrad``, ``weight_decay`` and ``maximize`` off), on the optimizer's own state
  tensors: ``exp_avg``, ``exp_avg_sq`` and ``step`` in ``optimizer.state`` are views of this module's flat
  buffers, so saving, loading and resetting the optimizer (``state.clear()`` at a merge) work as with PyTorch's
  step, and either step can continue where the other stopped.

The result equals autograd + ``th.optim.Adam`` up to float32 rounding (tests/test_numpy_update.py). Anything
else (an accelerator, another optimizer or activation, a residual with other modules, parameters in a features
extractor) is refused by :func:`numpy_update_unsupported` and trained by autograd.
"""

import math
from typing import cast

import numpy as np
import torch as th
from torch import nn

#: Activations the NumPy step implements
_ACTIVATIONS = (nn.ReLU, nn.Tanh)


def _hidden_layers(residual: nn.Sequential) -> list[tuple[nn.Linear, nn.LayerNorm | None, nn.Module]] | str:
    """
    The hidden layers of a residual as ``(linear, layer_norm or None, activation)``, or why it is not a chain of
    ``Linear``, optional ``LayerNorm`` (affine, over the layer's units) and ``ReLU`` / ``Tanh``, ending with an
    ``nn.Linear``.
    """
    modules = list(residual)
    if not modules or type(modules[-1]) is not nn.Linear:
        return "the residual does not end with an nn.Linear"
    if any(type(module) is nn.Linear and module.bias is None for module in modules):
        return "a Linear layer of the residual has no bias"
    layers: list[tuple[nn.Linear, nn.LayerNorm | None, nn.Module]] = []
    position = 0
    while position < len(modules) - 1:
        linear = modules[position]
        if type(linear) is not nn.Linear:
            return f"layer {position} of the residual is a {type(linear).__name__}, not one of ['Linear']"
        following = modules[position + 1]
        norm = following if isinstance(following, nn.LayerNorm) and type(following) is nn.LayerNorm else None
        if norm is not None:
            if not (
                norm.elementwise_affine and norm.bias is not None and tuple(norm.normalized_shape) == (linear.out_features,)
            ):
                return f"layer {position + 1} of the residual is a LayerNorm other than over its units with weight and bias"
            position += 1
        activation = modules[position + 1]
        if type(activation) not in _ACTIVATIONS:
            return (
                f"layer {position + 1} of the residual is a {type(activation).__name__}, not one of "
                f"{[t.__name__ for t in _ACTIVATIONS]}"
            )
        layers.append((linear, norm, activation))
        position += 2
    return layers


def _row_mean(values: np.ndarray) -> np.ndarray:
    """
    ``values.mean(axis=1, keepdims=True)`` by the same two operations (``np.add.reduce``, then ``true_divide`` by the
    count), so the same bits, without ``np.mean``'s dispatch, which costs more than the sum on a batch's rows.
    """
    total = np.add.reduce(values, axis=1, keepdims=True)
    return np.true_divide(total, np.intp(values.shape[1]), out=total, casting="unsafe")


def take_actions(values: np.ndarray, actions: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """
    ``np.take_along_axis(values, actions, axis=1)`` (``values [batch, n_actions]``, ``actions [batch, 1]``): the value
    of each row's action ``[batch, 1]``, a copy, by one fancy index (``take_along_axis`` builds its index arrays on
    every call).

    :param rows: ``arange(batch)``, where the caller keeps one; ``None``: made here
    """
    taken: np.ndarray = values[np.arange(len(values)) if rows is None else rows, actions[:, 0]]
    return taken[:, None]


def scalar_mean(values: np.ndarray) -> float:
    """``float(values.mean())`` of a float32 array, by ``np.mean``'s own operations (the same bits), without its dispatch."""
    return float(values.dtype.type(np.add.reduce(values, axis=None) / np.intp(values.size)))


class Activations(list[np.ndarray]):
    """
    The input and the output of every layer of a forward pass (see :meth:`NumpyResidualUpdate.forward`), with, for
    each hidden layer, its ``LayerNorm``'s normalised input ``xhat`` and ``1 / std`` (``None`` without one).
    """

    norms: list[tuple[np.ndarray, np.ndarray] | None]


def numpy_update_unsupported(residual: nn.Module, optimizer: th.optim.Optimizer, device: th.device) -> str | None:
    """
    Why the NumPy step cannot train this residual with this optimizer (``None`` if it can).

    :param residual: The residual network
    :param optimizer: Its optimizer
    :param device: The device of the model
    :return: The reason, or ``None``
    """
    if device.type != "cpu":
        return f"the model is on {device}"
    if type(residual) is not nn.Sequential:
        return f"the residual is a {type(residual).__name__}, not an nn.Sequential"
    layers = _hidden_layers(residual)
    if isinstance(layers, str):
        return layers
    if any(param.dtype != th.float32 or not param.is_contiguous() for param in residual.parameters()):
        return "the residual's parameters are not contiguous float32"
    if residual._forward_hooks or residual._forward_pre_hooks or residual._backward_hooks:
        return "the residual has hooks"
    if type(optimizer) is not th.optim.Adam:
        return f"the optimizer is {type(optimizer).__name__}, not torch.optim.Adam"
    if len(optimizer.param_groups) != 1:
        return "the optimizer has several parameter groups"
    group = optimizer.param_groups[0]
    if group.get("amsgrad") or group.get("weight_decay") or group.get("maximize") or group.get("capturable"):
        return "the optimizer uses amsgrad, weight_decay, maximize or capturable"
    if group.get("differentiable") or isinstance(group["lr"], th.Tensor) or isinstance(group["betas"][0], th.Tensor):
        return "the optimizer has a tensor learning rate or betas, or is differentiable"
    if [id(param) for param in group["params"]] != [id(param) for param in residual.parameters()]:
        return "the optimizer's parameters are not exactly the residual's"
    return None


class NumpyResidualUpdate:
    """
    The residual's gradient step in NumPy (see the module's description). Check
    :func:`numpy_update_unsupported` first; :meth:`matches` tells whether this instance still belongs to the residual
    and optimizer (e.g. after the policy was replaced by a load).

    :param residual: The residual: ``nn.Sequential`` of ``Linear`` layers with ``ReLU`` / ``Tanh`` between them, and
        optionally a ``LayerNorm`` after each hidden ``Linear``
    :param optimizer: Its ``th.optim.Adam`` optimizer
    :param loss: ``"huber"`` (smooth L1 with beta 1, mean over the batch) or ``"mse"`` (mean squared error)
    """

    def __init__(self, residual: nn.Sequential, optimizer: th.optim.Optimizer, loss: str) -> None:
        if loss not in ("huber", "mse"):
            raise ValueError(f"loss must be 'huber' or 'mse', got {loss!r}")
        self.residual = residual
        self.optimizer = optimizer
        self.loss = loss
        layers = _hidden_layers(residual)
        if isinstance(layers, str):
            raise ValueError(f"the NumPy step cannot train this residual: {layers}")
        output = list(residual)[-1]
        assert isinstance(output, nn.Linear), "the residual ends with its output Linear (checked by _hidden_layers)"
        self._linears: list[nn.Linear] = [linear for linear, _, _ in layers] + [output]
        self._tanh = [type(activation) is nn.Tanh for _, _, activation in layers]
        self.params: list[nn.Parameter] = list(residual.parameters())
        # NumPy views of the parameters ([out, in] weights, [out] biases), in the order of residual.parameters()
        self._param_arrays = [param.detach().numpy() for param in self.params]
        position = {id(param): index for index, param in enumerate(self.params)}
        # Indices into the parameters of each Linear's (weight, bias) and each hidden layer's LayerNorm (or None)
        self._linear_index = [(position[id(linear.weight)], position[id(linear.bias)]) for linear in self._linears]
        self._norm_index = [
            None if norm is None else (position[id(norm.weight)], position[id(norm.bias)]) for _, norm, _ in layers
        ]
        self._norm_eps = [0.0 if norm is None else float(norm.eps) for _, norm, _ in layers]
        sizes = [param.numel() for param in self.params]
        self._bounds = list(zip(np.cumsum([0, *sizes[:-1]]).tolist(), np.cumsum(sizes).tolist(), strict=True))
        n_total = sum(sizes)
        # Flat float32 buffers: gradients, Adam's moments, scratch; per-parameter views of them
        self._grad = np.zeros(n_total, dtype=np.float32)
        self._exp_avg = np.zeros(n_total, dtype=np.float32)
        self._exp_avg_sq = np.zeros(n_total, dtype=np.float32)
        self._scratch = np.zeros(n_total, dtype=np.float32)
        self._scratch2 = np.zeros(n_total, dtype=np.float32)
        self._row_index = np.arange(0)
        self._grad_views = [
            self._grad[a:b].reshape(param.shape) for (a, b), param in zip(self._bounds, self.params, strict=True)
        ]
        # The optimizer state this instance installed (tensor views of the flat buffers), to detect a replacement
        self._installed: list[tuple[th.Tensor, th.Tensor, th.Tensor]] | None = None
        # One step counter per parameter, as PyTorch keeps them (its Adam increments each), in one array
        self._steps = np.zeros(len(self.params), dtype=np.float32)

    def matches(self, residual: nn.Module, optimizer: th.optim.Optimizer) -> bool:
        """Whether this instance trains exactly this residual with this optimizer."""
        return (
            residual is self.residual
            and optimizer is self.optimizer
            and all(param is mine for param, mine in zip(optimizer.param_groups[0]["params"], self.params, strict=True))
        )

    # ------------------------------------------------------------------ optimizer state

    def _sync_state(self) -> None:
        """Make ``optimizer.state`` hold views of the flat buffers, adopting what is there (fresh, loaded or ours)."""
        state = self.optimizer.state
        installed = self._installed
        if installed is not None and all(
            (entry := state.get(param)) is not None
            and entry.get("exp_avg") is mine[0]
            and entry.get("exp_avg_sq") is mine[1]
            and entry.get("step") is mine[2]
            for param, mine in zip(self.params, installed, strict=True)
        ):
            return
        # Fresh (state cleared at a merge, or never stepped) or replaced (loaded, or stepped by PyTorch's Adam)
        steps = []
        for param, (a, b) in zip(self.params, self._bounds, strict=True):
            entry = state.get(param)
            if entry and "exp_avg" in entry:
                self._exp_avg[a:b] = entry["exp_avg"].detach().reshape(-1).cpu().numpy()
                self._exp_avg_sq[a:b] = entry["exp_avg_sq"].detach().reshape(-1).cpu().numpy()
                steps.append(float(entry["step"]))
            else:
                self._exp_avg[a:b] = 0.0
                self._exp_avg_sq[a:b] = 0.0
                steps.append(0.0)
        if len(set(steps)) > 1:
            raise ValueError(f"the optimizer's parameters have different step counts {steps}")
        # Fresh step counters: an optimizer state saved earlier must not alias the new ones
        self._steps = np.full(len(self.params), steps[0], dtype=np.float32)
        installed = []
        for index, (param, (a, b)) in enumerate(zip(self.params, self._bounds, strict=True)):
            step = th.from_numpy(self._steps[index : index + 1]).view(())
            exp_avg = th.from_numpy(self._exp_avg[a:b]).view(param.shape)
            exp_avg_sq = th.from_numpy(self._exp_avg_sq[a:b]).view(param.shape)
            state[param] = {"step": step, "exp_avg": exp_avg, "exp_avg_sq": exp_avg_sq}
            installed.append((exp_avg, exp_avg_sq, step))
        self._installed = installed

    # ------------------------------------------------------------------ the step

    def forward(self, x: np.ndarray) -> Activations:
        """
        :param x: Features ``[batch, in]``, float32
        :return: The input and the output of every layer (after its activation): ``[x, h_1, ..., Q^R(x, .)]``
        """
        activations = Activations([x])
        activations.norms = []
        h = x
        last = len(self._linears) - 1
        arrays = self._param_arrays
        for index in range(last + 1):
            weight_index, bias_index = self._linear_index[index]
            h = h @ arrays[weight_index].T
            h += arrays[bias_index]
            if index < last:
                norm_index = self._norm_index[index]
                if norm_index is not None:
                    # LayerNorm over the units of each row: xhat = (h - mean) / sqrt(var + eps), h = g * xhat + b
                    h -= _row_mean(h)
                    rstd = _row_mean(h * h)
                    rstd += self._norm_eps[index]
                    np.sqrt(rstd, out=rstd)
                    np.reciprocal(rstd, out=rstd)
                    h *= rstd
                    activations.norms.append((h, rstd))
                    h = h * arrays[norm_index[0]]  # a new array: xhat stays for the backward pass
                    h += arrays[norm_index[1]]
                else:
                    activations.norms.append(None)
                if self._tanh[index]:
                    np.tanh(h, out=h)
                else:
                    np.maximum(h, 0.0, out=h)
            activations.append(h)
        return activations

    def step(
        self,
        activations: Activations,
        actions: np.ndarray,
        bellman_residual: np.ndarray,
        weights: np.ndarray | None,
        max_grad_norm: float | None,
    ) -> tuple[float, np.ndarray]:
        """
        One gradient step of the loss of ``Q^R(s, a)`` against the Bellman residual.

        :param activations: :meth:`forward` of the batch's features (its first ``batch`` rows are used)
        :param actions: Actions ``[batch, 1]`` (integers)
        :param bellman_residual: Regression targets ``y`` ``[batch, 1]``, float32
        :param weights: Importance-sampling weights ``[batch, 1]`` (the loss is ``mean(w * loss)``), or ``None``
        :param max_grad_norm: Clip the joint gradient norm to this, or ``None``
        :return: The loss, and ``Q^R(s, a) - y`` ``[batch, 1]`` (the TD errors of prioritized replay)
        """
        self._sync_state()
        batch_size = len(actions)
        q_values = activations[-1][:batch_size]
        actions = actions.astype(np.int64, copy=False)
        rows = self._rows(batch_size)
        diff = take_actions(q_values, actions, rows)
        diff -= bellman_residual  # [batch, 1] = Q^R(s, a) - y
        if self.loss == "huber":
            abs_diff = np.abs(diff)
            losses = np.where(abs_diff < 1.0, 0.5 * diff * diff, abs_diff - 0.5)
            grad_q = np.clip(diff, -1.0, 1.0)
        else:
            losses = diff * diff
            grad_q = 2.0 * diff
        if weights is not None:
            losses = losses * weights
            grad_q *= weights
        grad_q *= 1.0 / batch_size
        loss = float(np.add.reduce(losses, axis=None)) / batch_size

        # Back-propagation: delta is the gradient of the loss at a layer's output
        delta = np.zeros(q_values.shape, dtype=np.float32)
        delta[rows, actions[:, 0]] = grad_q[:, 0]
        grads = self._grad_views
        arrays = self._param_arrays
        for index in range(len(self._linears) - 1, -1, -1):
            inputs = activations[index][:batch_size]
            weight_index, bias_index = self._linear_index[index]
            np.matmul(delta.T, inputs, out=grads[weight_index])
            np.add.reduce(delta, axis=0, out=grads[bias_index])
            if index > 0:
                delta = delta @ arrays[weight_index]
                if self._tanh[index - 1]:
                    delta *= 1.0 - inputs * inputs
                else:
                    delta *= inputs > 0.0
                norm_index = self._norm_index[index - 1]
                if norm_index is not None:
                    delta = self._norm_backward(delta, activations.norms[index - 1], norm_index, batch_size)

        grad = self._grad
        if max_grad_norm is not None:
            total_norm = math.sqrt(float(np.dot(grad, grad)))
            if total_norm > max_grad_norm:
                grad *= max_grad_norm / (total_norm + 1e-6)
        self._adam(grad)
        return loss, diff

    def _rows(self, batch_size: int) -> np.ndarray:
        """``arange(batch_size)``, kept between steps (the row index of the taken actions' gather and scatter)."""
        if len(self._row_index) != batch_size:
            self._row_index = np.arange(batch_size)
        return self._row_index

    def _norm_backward(
        self, delta: np.ndarray, norm: tuple[np.ndarray, np.ndarray] | None, norm_index: tuple[int, int], batch_size: int
    ) -> np.ndarray:
        """
        Back-propagate through a ``LayerNorm``: its weight's and bias's gradients, and the gradient at its input.

        :param delta: The gradient at the ``LayerNorm``'s output ``[batch, units]``
        :param norm: ``xhat`` and ``1 / std`` of the forward pass
        :param norm_index: Indices of its weight and bias among the parameters
        :param batch_size: The rows of the batch (the forward pass may hold more)
        :return: The gradient at its input ``[batch, units]``
        """
        assert norm is not None
        xhat, rstd = norm[0][:batch_size], norm[1][:batch_size]
        weight_index, bias_index = norm_index
        grads = self._grad_views
        np.add.reduce(delta * xhat, axis=0, out=grads[weight_index])
        np.add.reduce(delta, axis=0, out=grads[bias_index])
        # NumPy types the product of arrays of unknown dtype as Any
        delta = cast(np.ndarray, delta * self._param_arrays[weight_index])
        projection = _row_mean(delta * xhat)
        delta -= _row_mean(delta)
        delta -= xhat * projection
        delta *= rstd
        return delta

    def _adam(self, grad: np.ndarray) -> None:
        """PyTorch's Adam update (``_single_tensor_adam``'s formula) on the flat buffers."""
        group = self.optimizer.param_groups[0]
        lr, eps = group["lr"], group["eps"]
        beta1, beta2 = group["betas"]
        self._steps += 1.0
        step = float(self._steps[0])
        step_size = lr / (1.0 - beta1**step)
        bias_correction2_sqrt = math.sqrt(1.0 - beta2**step)
        exp_avg, exp_avg_sq, scratch, scratch2 = self._exp_avg, self._exp_avg_sq, self._scratch, self._scratch2
        # exp_avg.lerp_(grad, 1 - beta1)
        np.subtract(grad, exp_avg, out=scratch)
        scratch *= 1.0 - beta1
        exp_avg += scratch
        # exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        exp_avg_sq *= beta2
        np.multiply(grad, grad, out=scratch)
        scratch *= 1.0 - beta2
        exp_avg_sq += scratch
        # param.addcdiv_(exp_avg, exp_avg_sq.sqrt() / bias_correction2_sqrt + eps, value=-step_size)
        np.sqrt(exp_avg_sq, out=scratch)
        scratch *= 1.0 / bias_correction2_sqrt
        scratch += eps
        np.divide(exp_avg, scratch, out=scratch2)
        scratch2 *= -step_size
        for param_array, (a, b) in zip(self._param_arrays, self._bounds, strict=True):
            param_array += scratch2[a:b].reshape(param_array.shape)
