"""Where a decoder runs: the one check of a device name, and the host/device boundary.

Training keeps everything on its device (``AutoDecoder``, ``SceneTrainer``: decoder,
codes, batches).  Test time is different: the inversion, the baking, the patch models
and the reports build their tensors on the CPU, next to numpy, OpenCV and the pose
solver, and most of them are small.  What costs there is the decoder's MLP, so a model
used at test time on an accelerator keeps its codes on the CPU and wraps its decoder in
a :class:`DeviceField`: every call moves the samples to the decoder's device and the
density and colour back, through autograd (``Tensor.to`` is differentiable), so the
callers, their optimisers and their observers see the same CPU tensors as before.
On the CPU nothing is wrapped (:func:`field_on` returns the decoder itself): the CPU
path is the same code, bit for bit.

    field = field_on(model.decoder, check_device("cuda", "--device"))
    sigma, rgb = field(x, d, code)          # x, d, code on the CPU; the MLP ran on the GPU
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from nerfels.errors import ConfigError
from nerfels.render.texture import TextureLookup

DEVICE_TYPES = ("cpu", "cuda", "mps")
"""Device types nerfels runs on (torch names more; none of the others was ever tried)."""


def check_device(name: str | torch.device, what: str = "device", *, here: bool = True) -> torch.device:
    """The ``torch.device`` named ``name`` if this torch can use it, else a one-line
    ConfigError naming ``what`` (the option: ``--device``) and the value: not a device
    name, a type outside ``DEVICE_TYPES``, CUDA or MPS unavailable, a CUDA index past
    the devices there are.  ``here=False`` checks the name only (the work runs on
    other machines: Ray tasks on a cluster, which check again where they run)."""
    text = str(name)
    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError, TypeError):
        raise ConfigError(f"{what} {text!r}: not a device name (expected cpu, cuda, cuda:N or mps)") from None
    if dev.type not in DEVICE_TYPES:
        raise ConfigError(f"{what} {text!r}: nerfels runs on {', '.join(DEVICE_TYPES)}, not {dev.type}")
    if not here:
        return dev
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"{what} {text!r}: this torch ({torch.__version__}) cannot use CUDA "
                              f"(torch.cuda.is_available() is False); use cpu")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise ConfigError(f"{what} {text!r}: this machine has {n} CUDA device(s), cuda:0 to cuda:{n - 1}")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"{what} {text!r}: this torch ({torch.__version__}) cannot use MPS "
                          f"(torch.backends.mps.is_available() is False); use cpu")
    return dev


def module_device(module: nn.Module) -> torch.device:
    """The device of ``module``'s first parameter (the CPU for a module without any)."""
    first = next(iter(module.parameters()), None)
    return torch.device("cpu") if first is None else first.device


def _to(t: Tensor | None, device: torch.device) -> Tensor | None:
    return None if t is None else t.to(device)


class DeviceField(nn.Module):
    """A decoder on its device, called with tensors anywhere (module docstring).

    The ``RadianceField`` protocol and what the callers read of a ``NerfelDecoder``:
    ``forward(x, d, code, fine=, density_noise=, texture=)`` and ``field(...)`` (the
    MLP's density and colour logits) return on ``x``'s device; ``config``,
    ``parameters()``, ``train()`` / ``eval()`` are the wrapped decoder's.
    """

    def __init__(self, decoder: nn.Module):
        super().__init__()
        self.decoder = decoder

    @property
    def config(self):
        return self.decoder.config

    @property
    def device(self) -> torch.device:
        """The device of the decoder's parameters."""
        return module_device(self.decoder)

    def forward(self, x: Tensor,  # [..., 3]
                d: Tensor,  # [..., 3]
                code: Tensor,  # [..., d_c] (or latents)
                *, fine: bool = False, density_noise: Tensor | None = None,  # [...]
                texture: TextureLookup | None = None, pe_alpha: float | None = None) -> tuple[Tensor, Tensor]:
        """``sigma [...]``, ``rgb [..., 3]`` of the wrapped decoder, on ``x``'s device."""
        dev, home = self.device, x.device
        extra = {} if texture is None else {"texture": TextureLookup(table=texture.table.to(dev),
                                                                      index=texture.index.to(dev))}
        if pe_alpha is not None:
            extra["pe_alpha"] = pe_alpha
        sigma, rgb = self.decoder(x.to(dev), d.to(dev), code.to(dev), fine=fine,
                                  density_noise=_to(density_noise, dev), **extra)
        return sigma.to(home), rgb.to(home)

    def field(self, x: Tensor, d: Tensor, code: Tensor,  # [..., 3], [..., 3], [..., d_c]
              *, fine: bool = False, density_noise: Tensor | None = None,
              pe_alpha: float | None = None) -> tuple[Tensor, Tensor]:
        """The wrapped decoder's ``field``: ``sigma [...]``, colour logits ``[..., 3]``, on ``x``'s device."""
        dev, home = self.device, x.device
        extra = {} if pe_alpha is None else {"pe_alpha": pe_alpha}
        sigma, logit = self.decoder.field(x.to(dev), d.to(dev), code.to(dev), fine=fine,
                                          density_noise=_to(density_noise, dev), **extra)
        return sigma.to(home), logit.to(home)


def unwrapped(decoder: nn.Module) -> nn.Module:
    """The decoder inside a :class:`DeviceField` (any other decoder as it is)."""
    return decoder.decoder if isinstance(decoder, DeviceField) else decoder


def field_on(decoder: nn.Module, device: str | torch.device) -> nn.Module:
    """``decoder`` moved to ``device`` (checked, ``check_device``) for callers that hold
    their tensors on the CPU: behind a :class:`DeviceField` on an accelerator, the
    decoder itself on the CPU.  Moves the module in place (``nn.Module.to``)."""
    dev = check_device(device)
    decoder = unwrapped(decoder).to(dev)
    return decoder if dev.type == "cpu" else DeviceField(decoder)


__all__ = ["DEVICE_TYPES", "check_device", "DeviceField", "field_on", "unwrapped", "module_device"]
