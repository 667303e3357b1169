"""Disparity from a stereo pair of numpy images: :class:`StereoMatcher`.

Shape letters: H x W image size (any size; the network's multiples of 32 are handled here).
Disparity is in pixels of the left view: the left pixel (y, x) sees the point that the right
image shows at (y, x - d). Image files in, output files out: :func:`ltnet.predict.predict_folder`.

Example:
    >>> import ltnet
    >>> left, right, _ = ltnet.load_demo_pair()  # Motorcycle: (500, 741, 3) uint8 RGB
    >>> matcher = ltnet.StereoMatcher(model="fast", max_disp=192, threads=2)
    >>> disp = matcher.compute(left, right)      # (H, W) float32, pixels of the left view
    >>> disp.shape, disp.dtype
    ((500, 741), dtype('float32'))
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn as nn
from torch.nn.modules.conv import _ConvNd

from .model.constants import (
    COST_SCALE,
    DEFAULT_MAX_DISP,
    DISP_MULTIPLE,
    IMAGENET_MEAN,
    IMAGENET_STD,
    MODELS,
    PRECISIONS,
    check_max_disp,
    padded_size,
    replicate_border_,
    round_up,
)
from .model.cost_volume import VOLUME_CHANNELS
from .model.loading import (
    NoDefaultWeightsWarning,
    PreliminaryWeightsWarning,
    WeightsLike,
    default_weights_available,
    load_model,
)
from .pair_order import PairOrder, SwappedPairWarning, warn_if_swapped
from .precision import PRECISION_CHOICES, resolve_precision

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PRECISIONS",
    "NoDefaultWeightsWarning",
    "PreliminaryWeightsWarning",
    "SwappedPairWarning",
    "StereoMatcher",
    "check_search_range",
    "default_weights_available",
    "load_model",
]

_UINT8_MAX = 255.0
# StereoMatcher's scale: a quarter to four times the input's size.
SCALE_RANGE = (0.25, 4.0)
_UINT16_MAX = 65535.0
_ACCEPTED_DTYPES = "uint8, uint16, or float16/32/64 in [0, 1]"


# ------------------------------------------------------------------------------------- inputs


def _prepare_image(name: str, image: Any) -> np.ndarray:
    """Check one input image; return it as (H, W, 3) float32 RGB in [0, 1]."""
    fn = "StereoMatcher.compute"
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{fn}: {name} must be a numpy array, got {type(image).__name__}")
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3)):
        raise ValueError(f"{fn}: {name} must be (H, W) grey or (H, W, 3) RGB, got shape {image.shape}")
    height, width = image.shape[:2]
    if height < 2 or width < 2:
        raise ValueError(f"{fn}: {name} must be at least 2 x 2 pixels, got {height} x {width}")
    if image.dtype == np.uint8:
        rgb = image.astype(np.float32) / np.float32(_UINT8_MAX)
    elif image.dtype == np.uint16:
        rgb = image.astype(np.float32) / np.float32(_UINT16_MAX)
    elif image.dtype in (np.float16, np.float32, np.float64):
        if not np.isfinite(image).all():
            raise ValueError(f"{fn}: {name} contains NaN or infinite values")
        low, high = float(image.min()), float(image.max())
        if low < 0.0 or high > 1.0:
            raise ValueError(
                f"{fn}: {name} must be in [0, 1] as a float image, got values in "
                f"[{low:g}, {high:g}] (divide 8-bit data by 255, or pass it as uint8)"
            )
        rgb = image.astype(np.float32)
    else:
        raise TypeError(f"{fn}: {name} must be {_ACCEPTED_DTYPES}, got dtype {image.dtype}")
    if rgb.ndim == 2:
        rgb = rgb[..., None]
    if rgb.shape[2] == 1:
        # The network is RGB: a grey image is the same intensity in all three channels.
        rgb = np.repeat(rgb, 3, axis=2)
    return rgb


def _fill_network_input(buffer: torch.Tensor, rgb: np.ndarray) -> None:
    """(H, W, 3) float RGB in [0, 1] -> ``buffer`` (1, 3, Hp, Wp), in place: normalised with the
    ImageNet mean / std, padded right and bottom by replicating the last column and row."""
    height, width = rgb.shape[:2]
    inner = buffer[0, :, :height, :width]
    inner.copy_(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1))
    inner.sub_(torch.tensor(IMAGENET_MEAN).view(3, 1, 1)).div_(torch.tensor(IMAGENET_STD).view(3, 1, 1))
    replicate_border_(buffer, height, width)


# ------------------------------------------------------------------------------------ matcher


def _cropped(map_: torch.Tensor, height: int, width: int) -> np.ndarray:
    """The (H, W) float32 top-left crop of a (1, 1, Hp, Wp) map, as a new array (the output may
    be a view of the matcher's reused buffers)."""
    return np.array(map_[0, 0, :height, :width].float().numpy(), dtype=np.float32, order="C", copy=True)


def _disparity_and_confidence(network: nn.Module, left: torch.Tensor, right: torch.Tensor):
    """(disparity, confidence), each (B, 1, Hp, Wp), from one two-view forward pass."""
    from .confidence import confidence_from_views

    forward_views = getattr(network, "forward_views", None)
    if forward_views is None:
        raise TypeError(
            f"StereoMatcher.compute: return_confidence needs a network with forward_views (an LTNet), "
            f"got {type(network).__name__}"
        )
    views = forward_views(left, right)
    return views["disp"], confidence_from_views(views)


# check_order="first": only the first pair a matcher computes is checked for swapped views.
CHECK_FIRST_PAIR = "first"


def check_search_range(fn: str, max_disp: int, width: int, argument: str = "max_disp") -> None:
    """A ValueError naming ``fn`` (when not empty) and ``argument`` unless the search range fits
    an image ``width`` px wide: ``max_disp <= max(width, DEFAULT_MAX_DISP)``.

    A disparity is below the image's width (the match ``x - d`` lies in the image), so a wider
    range finds nothing more; it only pads the image to ``max_disp`` columns (the cost volume
    shifts over that many), at the cost of memory and time: ``--max-disp 5000`` on a 640-px
    pair ran 92 s and peaked at 16 GB. Up to the default range (192 px) is allowed at any
    width, as small images have always been padded to it. Refused rather than clipped: the
    range is the caller's setting, and clipping it would change the network between images.
    """
    limit = max(int(width), DEFAULT_MAX_DISP)
    if max_disp > limit:
        raise ValueError(
            f"{fn + ': ' if fn else ''}{argument} {max_disp} is wider than the image ({width} px wide: its "
            f"disparities are below {width}); give {argument} {limit} or less"
        )


def _check_scale(scale: Any) -> float:
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)):
        raise TypeError(f"StereoMatcher: scale must be a number, got {type(scale).__name__}")
    if not SCALE_RANGE[0] <= float(scale) <= SCALE_RANGE[1]:
        raise ValueError(f"StereoMatcher: scale must be in [{SCALE_RANGE[0]}, {SCALE_RANGE[1]}], got {scale}")
    return float(scale)


class StereoMatcher:
    """LTNet on numpy images: normalise, pad, run, crop.

    By default the network runs as an optimised copy of :attr:`model`
    (:func:`ltnet.model.optimize.optimize_for_inference`: BatchNorms folded, channels-last
    convolutions, LeakyReLUs and residual adds fused into the convolutions, bf16 weights for
    ``precision="bf16"``), built at the first :meth:`compute` or
    :meth:`warmup`. The padded input tensors are kept and refilled while the image size stays
    the same (video); :meth:`warmup` prepares everything for one size ahead of the first frame.

    Args:
        weights: a checkpoint path or dict, ours or published, or None for the packaged
            default weights; see :func:`load_model`. Default: None.
        max_disp: disparity search range in pixels, any int >= 1. The network runs at the next
            multiple of 32 (:attr:`network_max_disp`) and the disparities are clipped to
            ``max_disp``. Default: 192.
        precision: "auto", "fp32", or "bf16" to run under ``torch.autocast("cpu",
            dtype=torch.bfloat16)`` (faster on CPUs with AMX / AVX512-BF16, emulated and slower
            on other AVX-512 CPUs, refused where oneDNN cannot run it, as on AVX2-only CPUs; bf16
            keeps 8 significant bits, so disparities move by a fraction of a pixel: within 0.05 px
            EPE of fp32 on the validation pairs). "auto" picks bf16 where the CPU runs it natively
            and fp32 elsewhere (:func:`ltnet.precision.resolve_precision`; ``ltnet info`` says what
            it picks here). Default: "auto".
        threads: torch intra-op threads for each :meth:`compute` call; the caller's setting is
            restored afterwards. None keeps whatever the process uses. Note that
            ``torch.set_num_threads`` is process-wide: do not run matchers with different
            ``threads`` concurrently from several Python threads. Default: None.
        optimize: run the optimised copy of the model (same disparities up to float rounding:
            ~1e-4 px in fp32). False runs :attr:`model` itself. A model without convolutions
            (a stand-in) always runs as given. Default: True.
        adapt_steps: test-time adaptation: before predicting a pair, this many self-supervised
            Adam steps on the pair itself (:func:`ltnet.adapt.adapt_to_pair`: photometric
            reconstruction of each view from the other, BatchNorm frozen, the best weights by
            the photometric check kept), starting from :attr:`model` for every new pair. 0: none.
            Each step costs about two forward passes (``docs/adaptation.md``). Default: 0.
        adapt_carry: for a stream: start each pair's adaptation from the weights the previous
            pair ended with (MADNet's online adaptation) instead of from :attr:`model`;
            :meth:`reset` goes back to :attr:`model`. Default: False.
        scale: run the network on the pair resized by this factor (bicubic up, area down) and
            bring the disparity back to the input's size and pixels. Above 1 the network's
            1/4-resolution cost volume samples the scene more finely: on pairs whose
            disparities are small against the range (indoor scenes, 10-60 px) 1.25 lowered
            EPE and bad-3 (``docs/default_weights.md``); on pairs with large disparities it
            costs accuracy. The network searches ``max_disp * scale`` pixels of the resized
            pair, and time grows with ``scale ** 2``. Any value in [0.25, 4]. Default: 1.0.
        model: which network: "default" (LTNet as published: the accurate choice) or "fast"
            (:class:`~ltnet.model.fast.FastLTNet`, the real-time one: ``docs/realtime.md`` has
            its time and accuracy). With ``weights=None`` it picks the packaged weights; with a
            checkpoint, None takes whichever network the checkpoint holds and a name must match
            it. The fast network searches at most the range it was trained with: of the
            packaged fast weights (64 px and 192 px) a search runs the narrowest that covers
            ``max_disp * scale``, and a wider one than 192 px is refused. Default: None (the
            default model when no weights are given).
        check_order: check cheaply (about 10 ms, :func:`ltnet.pair_order.check_pair_order`)
            that left and right are not swapped, and warn
            (:class:`~ltnet.pair_order.SwappedPairWarning`) when they look swapped: "first"
            checks the first pair this matcher computes (one rig: its order holds for every
            frame, and a real-time loop does not pay 10 ms a frame), True every pair (folders of
            pairs from anywhere: :func:`ltnet.predict_folder` asks for it), False none.
            Default: "first".

    Attributes:
        model: the underlying :class:`ltnet.model.LTNet` (eval mode) with the weights as loaded.
            Assigning another model (or changing ``precision`` / ``optimize``) rebuilds the
            optimised copy at the next call; after changing the model's weights in place, call
            :meth:`reset`.
        trained: False when the model is a random initialisation (no weights given, none shipped).
        precision: the precision that runs, "fp32" or "bf16" ("auto" resolved at construction).
        precision_reason: why: "asked for", or what "auto" found on this CPU.
        max_disp: the range asked for; disparities are clipped to it.
        network_max_disp: the network's range in the pixels it sees, ``max_disp * scale``
            rounded up to a multiple of 32.
        scale: the factor the pair is resized by before the network.
        check_order: whether :meth:`compute` checks the pair's order.
        last_pair_order: the :class:`~ltnet.pair_order.PairOrder` of the last pair checked, or None.

    :meth:`compute` calls on one matcher from several Python threads run one after the other
    (they share the input buffers).

    Raises:
        ValueError / TypeError: an argument is invalid (the message names it).

    Example:
        >>> from ltnet.io.demo import load_demo_pair
        >>> left, right, _ = load_demo_pair()
        >>> matcher = StereoMatcher(model="fast", max_disp=192)
        >>> matcher.warmup(*left.shape[:2])       # build and run once for this size
        >>> disp, confidence = matcher.compute(left, right, return_confidence=True)
        >>> bool(0 <= disp.min() and disp.max() <= 192 and 0 <= confidence.min() <= confidence.max() <= 1)
        True
    """

    def __init__(
        self,
        weights: WeightsLike = None,
        *,
        max_disp: int = DEFAULT_MAX_DISP,
        precision: str = "auto",
        threads: int | None = None,
        optimize: bool = True,
        adapt_steps: int = 0,
        adapt_carry: bool = False,
        scale: float = 1.0,
        model: str | None = None,
        check_order: bool | str = "first",
    ) -> None:
        if model is not None and model not in MODELS:
            raise ValueError(f"StereoMatcher: model must be one of {MODELS}, got {model!r}")
        if isinstance(max_disp, bool) or not isinstance(max_disp, (int, np.integer)):
            raise TypeError(f"StereoMatcher: max_disp must be an int, got {type(max_disp).__name__}")
        if max_disp < 1:
            raise ValueError(f"StereoMatcher: max_disp must be a positive int (pixels), got {max_disp}")
        self._set_options(precision, threads, optimize)
        self._set_adaptation(adapt_steps, adapt_carry)
        self._set_check_order(check_order)
        self.scale = _check_scale(scale)
        self.trained = weights is not None or default_weights_available(model or "default")
        self.max_disp = int(max_disp)
        self.network_max_disp = round_up(math.ceil(self.max_disp * self.scale), DISP_MULTIPLE)
        self.model = load_model(weights, max_disp=self.network_max_disp, model=model)
        # The fast model runs at the range it was trained with (its cost head has one output a
        # bin); the disparities are clipped to max_disp as for a wider LTNet range.
        self.network_max_disp = max(self.network_max_disp, int(self.model.max_disp))
        self._init_runtime()

    @property
    def model_name(self) -> str:
        """Which network runs: "default" (LTNet) or "fast" (FastLTNet)."""
        return getattr(self.model, "model_name", "default")

    @classmethod
    def from_model(
        cls,
        model: nn.Module,
        *,
        max_disp: int | None = None,
        precision: str = "auto",
        threads: int | None = None,
        optimize: bool = True,
        check_order: bool | str = "first",
    ) -> StereoMatcher:
        """Wrap a model that is already built (e.g. one just trained, or a stand-in in tests).

        Args:
            model: any module with LTNet's eval interface: ``forward(left, right)`` on
                (1, 3, H, W) ImageNet-normalised images, H and W multiples of 32, returning
                (1, 1, H, W) disparity in pixels. It is put in eval mode (and otherwise not
                changed: the optimised network is a copy).
            max_disp: its search range; default: ``model.max_disp``.
            precision: as in :class:`StereoMatcher`.
            threads: as in :class:`StereoMatcher`.
            optimize: as in :class:`StereoMatcher`.
            check_order: as in :class:`StereoMatcher`.
        """
        if max_disp is None:
            max_disp = getattr(model, "max_disp", None)
            if max_disp is None:
                raise ValueError("StereoMatcher.from_model: model has no max_disp; pass max_disp")
        matcher = cls.__new__(cls)
        matcher.max_disp = matcher.network_max_disp = check_max_disp("StereoMatcher.from_model", max_disp)
        matcher._set_options(precision, threads, optimize)
        matcher._set_adaptation(0, False)
        matcher._set_check_order(check_order)
        matcher.scale = 1.0
        matcher.trained = True
        matcher.model = model.eval()
        matcher._init_runtime()
        return matcher

    def _set_options(self, precision: str, threads: int | None, optimize: bool) -> None:
        if precision not in PRECISION_CHOICES:
            raise ValueError(f"StereoMatcher: precision must be one of {PRECISION_CHOICES}, got {precision!r}")
        if threads is not None:
            if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
                raise TypeError(f"StereoMatcher: threads must be an int or None, got {type(threads).__name__}")
            if threads < 1:
                raise ValueError(f"StereoMatcher: threads must be >= 1, got {threads}")
            threads = int(threads)
        if not isinstance(optimize, bool):
            raise TypeError(f"StereoMatcher: optimize must be a bool, got {type(optimize).__name__}")
        # The precision that runs ("auto" resolved), and why it was chosen.
        try:
            self.precision, self.precision_reason = resolve_precision(precision)
        except ValueError as error:  # bf16 where oneDNN cannot run it
            raise ValueError(f"StereoMatcher: {error}") from None
        self.threads = threads
        self.optimize = optimize

    def _set_check_order(self, check_order: bool | str) -> None:
        if not (isinstance(check_order, bool) or check_order == CHECK_FIRST_PAIR):
            raise TypeError(f"StereoMatcher: check_order must be True, False or 'first', got {check_order!r}")
        self.check_order = check_order
        self.last_pair_order: PairOrder | None = None
        self._order_checked = False

    def _set_adaptation(self, steps: int, carry: bool) -> None:
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"StereoMatcher: adapt_steps must be an int >= 0, got {steps!r}")
        if not isinstance(carry, bool):
            raise TypeError(f"StereoMatcher: adapt_carry must be a bool, got {type(carry).__name__}")
        self.adapt_steps = int(steps)
        self.adapt_carry = carry
        self.last_adaptation = None  # the AdaptationRecord of the last adapted pair
        self._adapted: nn.Module | None = None  # the carried weights (adapt_carry)

    def _init_runtime(self) -> None:
        # Derived state, rebuilt on demand: the network that runs (with what it was built from)
        # and the padded inputs (2, 1, 3, Hp, Wp) of the last size.
        self._network: nn.Module | None = None
        self._network_source: tuple[Any, ...] | None = None
        self._inputs: torch.Tensor | None = None
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        # A lock cannot be pickled or deep-copied; the derived state is rebuilt on demand.
        state = dict(self.__dict__)
        for key in ("_network", "_network_source", "_inputs", "_lock"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._init_runtime()

    def __repr__(self) -> str:
        return (
            f"StereoMatcher(max_disp={self.max_disp}, precision={self.precision!r}, "
            f"threads={self.threads}, optimize={self.optimize}, adapt_steps={self.adapt_steps}, "
            f"scale={self.scale}, trained={self.trained})"
        )

    @property
    def network(self) -> nn.Module:
        """The module :meth:`compute` runs: the optimised copy of :attr:`model` (built now if
        needed), or :attr:`model` itself when ``optimize`` is False or it has no convolutions."""
        source = (self.model, self.precision, self.optimize)
        current = self._network_source
        if current is None or current[0] is not source[0] or current[1:] != source[1:]:
            self._network = self._build_network()
            self._network_source = source
        return self._network

    def _build_network(self) -> nn.Module:
        if not self.optimize or not any(isinstance(m, _ConvNd) for m in self.model.modules()):
            return self.model
        from .model.optimize import optimize_for_inference

        return optimize_for_inference(self.model, precision=self.precision)

    def reset(self) -> None:
        """Drop the optimised network and the input buffers; the next call rebuilds them from
        :attr:`model` (needed after changing its weights in place)."""
        with self._lock:
            self._network = self._network_source = self._inputs = None
            self._adapted = None

    def _compute_adapted(
        self, left_rgb: np.ndarray, right_rgb: np.ndarray, return_confidence: bool
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """:meth:`compute` with test-time adaptation (``adapt_steps`` > 0)."""
        from .adapt import adapt_to_pair
        from .model.inputs import prepare_pair

        def tensor(rgb: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).unsqueeze(0)

        with self._lock, self._thread_scope():
            start = self._adapted if self.adapt_carry and self._adapted is not None else self.model
            result = adapt_to_pair(
                start,
                tensor(left_rgb),
                tensor(right_rgb),
                steps=self.adapt_steps,
                precision=self.precision,
                optimize=self.optimize and start is self.model,
            )
            self.last_adaptation = result.record
            if self.adapt_carry:
                self._adapted = result.model
            height, width = left_rgb.shape[:2]
            disp = self._clipped(_cropped(result.disp, height, width))
            if not return_confidence:
                return disp
            # The confidence of the adapted weights: one more forward pass, with their views.
            x_left, x_right = prepare_pair(tensor(left_rgb), tensor(right_rgb), self.network_max_disp)
            autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.precision == "bf16")
            with torch.inference_mode(), autocast:
                _, confidence = _disparity_and_confidence(result.model, x_left, x_right)
            return disp, _cropped(confidence, height, width)

    def _clipped(self, disparity: np.ndarray) -> np.ndarray:
        """``disparity`` (in the pixels the network saw) clipped in place to :attr:`max_disp`
        (times :attr:`scale`), where the network's range is wider."""
        limit = self.max_disp * self.scale
        if limit < self.network_max_disp:
            np.minimum(disparity, np.float32(limit), out=disparity)
        return disparity

    def _check_memory(self, padded: tuple[int, int]) -> None:
        """The largest op of the forward pass, the geometry target volume (8 channels x D bins at
        1/4 resolution: LTNet's, and FastLTNet's 4 with the copy of its expanded attention),
        held against ltnet.ops' memory limit before the pair's first allocation."""
        from .ops import check_output_bytes, geometry_target_volume_bytes  # the kernels load with the model

        rows, columns = (side // COST_SCALE for side in padded)
        bins = self.network_max_disp // COST_SCALE
        # Meta tensors: shapes only, nothing allocated.
        attention = torch.empty((1, VOLUME_CHANNELS, bins, rows, columns), device="meta")
        target = torch.empty((1, VOLUME_CHANNELS, rows, columns), device="meta")
        nbytes = geometry_target_volume_bytes(attention, target, "left", row_buffers=False)
        what = f"the cost volume of {padded[1]} x {padded[0]} at max_disp {self.network_max_disp}"
        check_output_bytes(f"StereoMatcher.compute: {what}", nbytes)

    def padded_size(self, height: int, width: int) -> tuple[int, int]:
        """The network input size for an H x W pair: multiples of 32, and at least max_disp wide
        (the cost volume needs max_disp columns to shift over)."""
        return padded_size(height, width, self.network_max_disp)

    @contextlib.contextmanager
    def _thread_scope(self) -> Iterator[None]:
        """Run with ``threads`` intra-op threads and put the caller's setting back, also on error."""
        if self.threads is None:
            yield
            return
        previous = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            torch.set_num_threads(previous)

    def _input_buffers(self, padded: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """(left, right) (1, 3, Hp, Wp) tensors, reused while the padded size stays the same."""
        if self._inputs is None or tuple(self._inputs.shape[-2:]) != padded:
            self._inputs = torch.empty((2, 1, 3) + padded)
        return self._inputs[0], self._inputs[1]

    def warmup(self, height: int, width: int) -> None:
        """Prepare for H x W pairs before the first real one: build the optimised network,
        allocate the input buffers and run the network once on a blank pair (oneDNN chooses and
        caches its kernels for each new shape on the first call, which makes it the slowest).

        Args:
            height: H of the pairs to come, >= 2.
            width: W of the pairs to come, >= 2.

        Raises:
            TypeError / ValueError: height or width is not an int >= 2.
        """
        for name, value in (("height", height), ("width", width)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"StereoMatcher.warmup: {name} must be an int, got {type(value).__name__}")
            if value < 2:
                raise ValueError(f"StereoMatcher.warmup: {name} must be >= 2, got {value}")
        blank = np.zeros((int(height), int(width), 3), dtype=np.uint8)
        self.compute(blank, blank, check_order=False)

    def compute(
        self,
        left: np.ndarray,
        right: np.ndarray,
        *,
        return_confidence: bool = False,
        check_order: bool | None = None,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Disparity of the left view of a rectified pair (and, if asked, its confidence).

        The images are normalised with the ImageNet mean / std and padded to the network's size
        (:meth:`padded_size`) on the right and at the bottom, then the result is cropped back.
        Padding at the far sides leaves every real pixel at its own column in both views, so
        disparities are unchanged, and the right-view candidates ``x - d`` of each real left
        pixel are the same real pixels as without padding (left padding would add padded
        columns as candidates). The padding replicates the border pixels rather than adding
        zeros: a constant band at the same columns of both images would be a strong, identical
        edge, a false match at disparity 0 for the pixels near it; replicated borders add no
        new edge.

        Args:
            left: (H, W) grey or (H, W, 3) RGB left image: uint8, uint16 (full range), or float
                in [0, 1]. Any H, W >= 2.
            right: the right image, same shape and kind.
            return_confidence: also return the per-pixel confidence (:mod:`ltnet.confidence`:
                the probability mass of the cost volume's top-k bins), from the same forward
                pass. Default: False.
            check_order: check that left and right are not swapped (a
                :class:`~ltnet.pair_order.SwappedPairWarning` when they look it; the result in
                :attr:`last_pair_order`). Default: None, as the matcher's :attr:`check_order` says.

        Returns:
            (H, W) float32 disparity in pixels of the left view, >= 0 (a new array: it does not
            share memory with the matcher's buffers); with ``return_confidence``, the tuple
            ``(disparity, confidence)``, confidence (H, W) float32 in [0, 1] (higher: more
            likely right).

        Raises:
            TypeError: an image is not a numpy array or has another dtype (e.g. int64, bool).
            ValueError: the shapes differ, an image is smaller than 2 x 2 or not grey / RGB,
                a float image has values outside [0, 1], NaN or inf, or ``max_disp`` is wider
                than the image (:func:`check_search_range`).
            ltnet.ops.OpMemoryLimitError: the cost volume, the forward pass's largest
                allocation, would need more than the memory limit
                (:func:`ltnet.ops.set_memory_limit`); checked before any allocation.
        """
        left_rgb = _prepare_image("left", left)
        right_rgb = _prepare_image("right", right)
        if left.shape != right.shape:
            raise ValueError(
                f"StereoMatcher.compute: left and right must have the same shape, got left "
                f"{left.shape} and right {right.shape}"
            )
        if not isinstance(return_confidence, bool):
            raise TypeError(
                f"StereoMatcher.compute: return_confidence must be a bool, got {type(return_confidence).__name__}"
            )
        if check_order is not None and not isinstance(check_order, bool):
            raise TypeError(
                f"StereoMatcher.compute: check_order must be a bool or None, got {type(check_order).__name__}"
            )
        check_search_range("StereoMatcher.compute", self.max_disp, left_rgb.shape[1])
        if check_order is None:
            check_order = self.check_order is True or (self.check_order == CHECK_FIRST_PAIR and not self._order_checked)
        if check_order:
            # stacklevel 3: the warning points at the caller of compute
            self.last_pair_order = warn_if_swapped(left_rgb, right_rgb, self.max_disp, stacklevel=3)
            self._order_checked = True
        if self.scale == 1.0:
            return self._compute_rgb(left_rgb, right_rgb, return_confidence)
        height, width = left_rgb.shape[:2]
        size = (max(2, round(width * self.scale)), max(2, round(height * self.scale)))
        resample = cv2.INTER_CUBIC if self.scale > 1 else cv2.INTER_AREA
        # Bicubic overshoots a little past [0, 1]; the network's normalisation does not mind.
        outputs = self._compute_rgb(
            cv2.resize(left_rgb, size, interpolation=resample),
            cv2.resize(right_rgb, size, interpolation=resample),
            return_confidence,
        )
        disp = outputs[0] if return_confidence else outputs
        # Back to the input's grid (linear: no value outside its neighbours') and its pixels.
        disp = cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR) / np.float32(self.scale)
        np.clip(disp, 0.0, np.float32(self.max_disp), out=disp)
        if not return_confidence:
            return disp
        confidence = np.clip(cv2.resize(outputs[1], (width, height), interpolation=cv2.INTER_LINEAR), 0.0, 1.0)
        return disp, confidence

    def _compute_rgb(
        self, left_rgb: np.ndarray, right_rgb: np.ndarray, return_confidence: bool
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """:meth:`compute` on checked (H, W, 3) float32 RGB images, in the network's pixels."""
        height, width = left_rgb.shape[:2]
        padded = self.padded_size(height, width)
        self._check_memory(padded)
        if self.adapt_steps:
            return self._compute_adapted(left_rgb, right_rgb, return_confidence)
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if self.precision == "bf16" else contextlib.nullcontext()
        with self._lock:
            network = self.network  # built outside inference mode: its weights stay normal tensors
            # Inference mode around the buffers too: tensors made in it can only be written in it.
            with self._thread_scope(), torch.inference_mode():
                x_left, x_right = self._input_buffers(padded)
                _fill_network_input(x_left, left_rgb)
                _fill_network_input(x_right, right_rgb)
                with autocast:
                    if return_confidence:
                        disp, confidence = _disparity_and_confidence(network, x_left, x_right)
                    else:
                        disp = network(x_left, x_right)
                if disp.shape != (1, 1) + padded:
                    raise RuntimeError(
                        f"StereoMatcher.compute: the model returned {tuple(disp.shape)}, expected "
                        f"(1, 1, {padded[0]}, {padded[1]})"
                    )
                result = self._clipped(_cropped(disp, height, width))
                return (result, _cropped(confidence, height, width)) if return_confidence else result
