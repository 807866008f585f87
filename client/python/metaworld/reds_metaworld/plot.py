"""Pictures of a live episode, drawn as the project's C++ plots are (model/plot.cc).

draw_reward_plot(): the reward over the steps with the true subtasks shaded
(bands), the failure phase greyed and hatched, the inferred subtask as a strip
under the curve and the confidence as a strip under that; captioned_frame():
a camera image scaled up with a reward bar and caption lines under it, for
the video. A line-for-line port of model/plot.cc (same layout, palette, fonts,
sizes), so a Meta-World live plot looks like one of reds-mujoco-demo. Images
are BGR uint8 arrays (OpenCV's order); needs OpenCV (opencv-python-headless,
pinned in requirements.txt). No shared state: thread-safe.
"""

import math
from typing import List, Optional, Sequence, Tuple

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
TITLE_SCALE = 0.6
LABEL_SCALE = 0.42
TICK_SCALE = 0.38
MAX_LEGEND_CHARS = 22
MIN_WIDTH = 240
MIN_HEIGHT = 160

WHITE = (255, 255, 255)
TEXT = (40, 40, 40)
AXIS = (90, 90, 90)
CURVE = (120, 40, 10)        # dark blue (BGR)
FAIL_GREY = (185, 185, 185)  # blended over the failure region
HATCH = (110, 110, 110)
NO_LABEL = (228, 228, 228)   # inferred strip where the label < 0
UNSURE = (40, 40, 200)       # confidence strip at confidence 0 (red)
# Strong hues, RGB; bands use a light tint of each, the strip the hue itself.
HUES = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
        (23, 190, 207), (227, 119, 194), (188, 189, 34), (140, 86, 75))
BAND_TINT = 0.33             # share of the hue in a band colour


def _lround(x: float) -> int:
    """C's lround: halves away from zero."""
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


def _hue(subtask: int) -> Tuple[int, int, int]:
    return HUES[subtask % len(HUES)]


def strong_color(subtask: int) -> Tuple[int, int, int]:
    """The inferred strip's colour of `subtask` (BGR)."""
    r, g, b = _hue(subtask)
    return (b, g, r)


def band_color(subtask: int) -> Tuple[int, int, int]:
    """The light colour (BGR) of ground-truth subtask `subtask`'s band
    (model/plot.h SubtaskBandColor)."""
    r, g, b = _hue(subtask)
    tint = lambda v: _lround(v * BAND_TINT + 255.0 * (1.0 - BAND_TINT))  # noqa: E731
    return (tint(b), tint(g), tint(r))


def _truncate(s: str, max_chars: int) -> str:
    if len(s) <= max_chars:
        return s
    if max_chars <= 2:
        return s[:max_chars]
    return s[:max_chars - 2] + ".."


def _text_size(s: str, scale: float) -> Tuple[int, int, int]:
    """(width, height, baseline) of `s` in pixels."""
    (w, h), baseline = cv2.getTextSize(s, FONT, scale, 1)
    return w, h, baseline


def _put_text(img: np.ndarray, s: str, origin, scale: float, color=TEXT) -> None:
    cv2.putText(img, s, (int(origin[0]), int(origin[1])), FONT, scale, color, 1, cv2.LINE_AA)


def _fit_text(s: str, scale: float, max_width: int) -> str:
    """Shortens `s` with ".." until it fits in `max_width` pixels."""
    out, n = s, len(s)
    while n > 3 and _text_size(out, scale)[0] > max_width:
        n -= 1
        out = _truncate(s, n)
    return out


def _nice_step(raw: float) -> float:
    """A "nice" step (1, 2, 2.5 or 5 times a power of ten) of about `raw`."""
    if not (raw > 0.0) or not math.isfinite(raw):
        return 1.0
    p = 10.0 ** math.floor(math.log10(raw))
    f = raw / p
    nice = 10.0
    if f <= 1.0:
        nice = 1.0
    elif f <= 2.0:
        nice = 2.0
    elif f <= 2.5:
        nice = 2.5
    elif f <= 5.0:
        nice = 5.0
    return nice * p


def _format_tick(v: float, step: float) -> str:
    decimals = 0
    if step < 1.0:
        decimals = int(math.ceil(-math.log10(step) - 1e-9))
    scaled = step * 10.0 ** decimals
    if abs(scaled - round(scaled)) > 1e-6:
        decimals += 1  # e.g. 0.25
    decimals = min(decimals, 6)
    if abs(v) < step * 1e-6:
        v = 0.0  # no "-0.0"
    return f"{v:.{decimals}f}"


def _runs(labels: Sequence[int], n: int) -> List[Tuple[int, int, int]]:
    """Runs of equal labels: (begin, end, label), end exclusive."""
    runs: List[List[int]] = []
    for t in range(n):
        if runs and runs[-1][2] == labels[t]:
            runs[-1][1] = t + 1
        else:
            runs.append([t, t + 1, int(labels[t])])
    return [tuple(r) for r in runs]


def _clip(img: np.ndarray, x: int, y: int, w: int, h: int) -> Optional[Tuple[int, int, int, int]]:
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, img.shape[1]), min(y + h, img.shape[0])
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1 - x0, y1 - y0


def _fill(img: np.ndarray, x: int, y: int, w: int, h: int, color) -> None:
    r = _clip(img, x, y, w, h)
    if r is not None:
        img[r[1]:r[1] + r[3], r[0]:r[0] + r[2]] = color


def _outline(img: np.ndarray, x: int, y: int, w: int, h: int, color) -> None:
    cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), color, 1)


def _blend(img: np.ndarray, x: int, y: int, w: int, h: int, color, alpha: float) -> None:
    r = _clip(img, x, y, w, h)
    if r is None:
        return
    roi = img[r[1]:r[1] + r[3], r[0]:r[0] + r[2]]
    overlay = np.empty_like(roi)
    overlay[:] = color
    roi[:] = cv2.addWeighted(overlay, alpha, roi, 1.0 - alpha, 0.0)


def _hatch(img: np.ndarray, x: int, y: int, w: int, h: int, spacing: int) -> None:
    """Diagonal hatching clipped to the rectangle."""
    r = _clip(img, x, y, w, h)
    if r is None:
        return
    x, y, w, h = r
    roi = np.ascontiguousarray(img[y:y + h, x:x + w])
    for lx in range(-h, w, spacing):
        cv2.line(roi, (lx, h), (lx + h, 0), HATCH, 1, cv2.LINE_AA)
    img[y:y + h, x:x + w] = roi


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)


def draw_reward_plot(reward: Sequence[float], *, title: str = "",
                     subtask_names: Sequence[str] = (),
                     true_subtask: Sequence[int] = (), inferred_subtask: Sequence[int] = (),
                     failed_from: int = -1, confidence: Sequence[Optional[float]] = (),
                     value_label: str = "reward", width: int = 900,
                     height: int = 420) -> np.ndarray:
    """The plot (height, width, 3) BGR uint8; model/plot.h RewardPlotData's fields.

    reward (T); true_subtask (T, shaded bands; -1 = none) and inferred_subtask
    (T, the strip) may be empty; failed_from: hatched from this step on (-1 =
    none); confidence (T, in [0, 1], None or NaN = blank) may be empty.
    ValueError for an empty reward, mismatched lengths or a size below
    MIN_WIDTH x MIN_HEIGHT.
    """
    n = len(reward)
    if n == 0:
        raise ValueError("reward plot: empty reward")
    for name, values in (("ground-truth labels", true_subtask),
                         ("inferred labels", inferred_subtask),
                         ("confidence values", confidence)):
        if len(values) not in (0, n):
            raise ValueError(f"reward plot: {len(values)} {name} for {n} steps")
    if failed_from < -1:
        raise ValueError(f"reward plot: failed_from {failed_from} (use -1 for none)")
    if width < MIN_WIDTH or height < MIN_HEIGHT:
        raise ValueError(f"reward plot: size {width}x{height} is below the minimum "
                         f"{MIN_WIDTH}x{MIN_HEIGHT}")
    reward = [float(r) for r in reward]
    confidence = [float("nan") if c is None else float(c) for c in confidence]
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    has_true = len(true_subtask) >= n
    has_inferred = len(inferred_subtask) >= n
    has_failure = 0 <= failed_from < n
    has_confidence = len(confidence) >= n and any(math.isfinite(c) for c in confidence)

    # --- Y range and ticks (the tick labels set the left margin).
    finite = [r for r in reward if math.isfinite(r)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    if hi - lo < 1e-12:
        pad = max(0.5, abs(lo) * 0.1)
        lo, hi = lo - pad, hi + pad
    pad = (hi - lo) * 0.04
    y_step = _nice_step((hi - lo + 2 * pad) / 5.0)
    y_lo = math.floor((lo - pad) / y_step) * y_step
    y_hi = math.ceil((hi + pad) / y_step) * y_step
    y_ticks = []
    v = y_lo
    while v <= y_hi + y_step * 1e-6:
        y_ticks.append(v)
        v += y_step
    tick_label_width = max(_text_size(_format_tick(v, y_step), TICK_SCALE)[0] for v in y_ticks)

    # --- Title.
    y_cursor = 10
    if title:
        text = _fit_text(title, TITLE_SCALE, width - 20)
        tw, th, baseline = _text_size(text, TITLE_SCALE)
        _put_text(img, text, ((width - tw) // 2, y_cursor + th), TITLE_SCALE)
        y_cursor += th + baseline + 6

    # Left margin: the rotated value label, then the y tick labels (and room
    # for the strips' labels).
    plot_left = 24 + tick_label_width + 10
    if has_inferred:
        plot_left = max(plot_left, _text_size("inferred", TICK_SCALE)[0] + 14)
    if has_confidence:
        plot_left = max(plot_left, _text_size("confidence", TICK_SCALE)[0] + 14)
    plot_right = width - 16

    # --- Legend: a swatch and a name per subtask, plus the failure swatch.
    num_legend = len(subtask_names)
    for labels in (true_subtask, inferred_subtask):
        for label in labels:
            num_legend = max(num_legend, int(label) + 1)
    swatch_w, swatch_h, row_h, gap = 16, 11, 18, 16
    legend = {"x": plot_left, "row_top": y_cursor, "any": False}

    def place(name, draw_swatch):
        item_w = swatch_w + 5 + _text_size(name, LABEL_SCALE)[0]
        if legend["any"] and legend["x"] + item_w > plot_right:
            legend["x"] = plot_left
            legend["row_top"] += row_h
        sx, sy = legend["x"], legend["row_top"] + (row_h - swatch_h) // 2
        draw_swatch(sx, sy, swatch_w, swatch_h)
        _outline(img, sx, sy, swatch_w, swatch_h, AXIS)
        th = _text_size(name, LABEL_SCALE)[1]
        _put_text(img, name, (sx + swatch_w + 5, legend["row_top"] + (row_h + th) // 2 - 1),
                  LABEL_SCALE)
        legend["x"] += item_w + gap
        legend["any"] = True

    for k in range(num_legend):
        name = (_truncate(subtask_names[k], MAX_LEGEND_CHARS)
                if k < len(subtask_names) and subtask_names[k] else f"subtask {k}")

        def swatch(x, y, w, h, k=k):
            _fill(img, x, y, w, h, band_color(k))
            if has_inferred:  # the strip's shade as a bar under the swatch
                _fill(img, x, y + h - 3, w, 3, strong_color(k))
        place(name, swatch)
    if has_failure:
        def failure_swatch(x, y, w, h):
            _fill(img, x, y, w, h, FAIL_GREY)
            _hatch(img, x, y, w, h, 5)
        place("failed", failure_swatch)
    if legend["any"]:
        y_cursor = legend["row_top"] + row_h + 6

    # --- Vertical layout below the plot.
    strip_h = 10 if has_inferred else 0
    strip_gap = 6 if has_inferred else 0
    confidence_h = 10 if has_confidence else 0
    confidence_gap = 4 if has_confidence else 0
    x_ticks_h, x_label_h = 16, 18
    plot_top = max(y_cursor, 8)
    plot_bottom = max(plot_top + 10, height - 6 - x_label_h - x_ticks_h - strip_gap - strip_h -
                      confidence_gap - confidence_h)
    px, py = plot_left, plot_top
    pw, ph = max(1, plot_right - plot_left), max(1, plot_bottom - plot_top)

    def x_of(t):
        return px + pw / 2.0 if n <= 1 else px + t / (n - 1) * pw

    def x_edge(t):
        return min(max(_lround(x_of(t)), px), px + pw)

    def y_of(v):
        return py + (y_hi - v) / (y_hi - y_lo) * ph

    def span(begin, end):
        return (px, px + pw) if n <= 1 else (x_edge(begin - 0.5), x_edge(end - 0.5))

    # --- Ground-truth bands.
    if has_true:
        for begin, end, label in _runs(true_subtask, n):
            if label < 0:
                continue
            x0, x1 = span(begin, end)
            if x1 > x0:
                _fill(img, x0, py, x1 - x0, ph, band_color(label))

    # --- Failure region: greyed and hatched.
    if has_failure:
        x0 = px if n <= 1 else x_edge(failed_from - 0.5)
        _blend(img, x0, py, px + pw - x0, ph, FAIL_GREY, 0.55)
        _hatch(img, x0, py, px + pw - x0, ph, 12)

    # --- Horizontal grid (darkens what is under it) and y ticks.
    for v in y_ticks:
        y = _lround(y_of(v))
        if py < y < py + ph:
            row = img[y, px:px + pw].astype(np.float64) * 0.86
            img[y, px:px + pw] = np.clip(np.rint(row), 0, 255).astype(np.uint8)
        cv2.line(img, (px - 4, y), (px, y), AXIS, 1)
        label = _format_tick(v, y_step)
        tw, th, _ = _text_size(label, TICK_SCALE)
        _put_text(img, label, (px - 7 - tw, y + th // 2), TICK_SCALE)

    # --- X ticks (integer steps).
    tick_bottom_y = py + ph + strip_gap + strip_h + confidence_gap + confidence_h
    max_ticks = max(2, pw // 70)
    x_step = max(1, int(_nice_step(max(1.0, (n - 1.0) / max_ticks))))
    for t in range(0, max(0, n - 1) + 1, x_step):
        x = _lround(x_of(t))
        cv2.line(img, (x, tick_bottom_y), (x, tick_bottom_y + 4), AXIS, 1)
        label = str(t)
        tw, th, _ = _text_size(label, TICK_SCALE)
        _put_text(img, label, (x - tw // 2, tick_bottom_y + 6 + th), TICK_SCALE)

    # --- Axis labels; the value label rotated, drawn on a small canvas.
    tw, th, _ = _text_size("step", LABEL_SCALE)
    _put_text(img, "step", (px + (pw - tw) // 2, tick_bottom_y + x_ticks_h + 4 + th), LABEL_SCALE)
    label = _fit_text(value_label, LABEL_SCALE, max(40, ph))
    rw, rh, baseline = _text_size(label, LABEL_SCALE)
    canvas = np.full((rh + baseline + 2, rw + 2, 3), 255, dtype=np.uint8)
    _put_text(canvas, label, (1, rh + 1), LABEL_SCALE)
    turned = cv2.rotate(canvas, cv2.ROTATE_90_COUNTERCLOCKWISE)
    tx, ty = 4, py + (ph - turned.shape[0]) // 2
    if (tx >= 0 and ty >= 0 and tx + turned.shape[1] <= width and
            ty + turned.shape[0] <= height):
        img[ty:ty + turned.shape[0], tx:tx + turned.shape[1]] = turned

    # --- The curve, broken at non-finite values.
    if n == 1 and math.isfinite(reward[0]):
        cv2.circle(img, (int(x_of(0)), int(y_of(reward[0]))), 3, CURVE, cv2.FILLED, cv2.LINE_AA)
    else:
        segment: List[Tuple[int, int]] = []

        def flush():
            if len(segment) >= 2:
                cv2.polylines(img, [np.array(segment, dtype=np.int32).reshape(-1, 1, 2)], False,
                              CURVE, 2, cv2.LINE_AA)
            elif len(segment) == 1:
                cv2.circle(img, segment[0], 2, CURVE, cv2.FILLED, cv2.LINE_AA)
            segment.clear()
        for t in range(n):
            if not math.isfinite(reward[t]):
                flush()
                continue
            segment.append((_lround(x_of(t)), _lround(y_of(reward[t]))))
        flush()

    # --- Plot frame (on top of bands and curve ends).
    _outline(img, px, py, pw, ph, AXIS)

    # --- Inferred-subtask strip.
    if has_inferred:
        sy = py + ph + strip_gap
        for begin, end, label in _runs(inferred_subtask, n):
            x0, x1 = span(begin, end)
            if x1 > x0:
                _fill(img, x0, sy, x1 - x0, strip_h,
                      NO_LABEL if label < 0 else strong_color(label))
        _outline(img, px, sy, pw, strip_h, AXIS)
        tw, th, _ = _text_size("inferred", TICK_SCALE)
        if px - 7 - tw >= 0:
            _put_text(img, "inferred", (px - 7 - tw, sy + (strip_h + th) // 2), TICK_SCALE)

    # --- Confidence strip: white where the model is confident, red where not.
    if has_confidence:
        sy = py + ph + strip_gap + strip_h + confidence_gap
        for t in range(n):
            c = confidence[t]
            if not math.isfinite(c):
                continue
            x0, x1 = (px, px + pw) if n <= 1 else (x_edge(t - 0.5), x_edge(t + 0.5))
            if x1 <= x0:
                continue
            w = min(max(c, 0.0), 1.0)
            _fill(img, x0, sy, x1 - x0, confidence_h,
                  tuple(_lround(u * (1.0 - w) + 255 * w) for u in UNSURE))
        _outline(img, px, sy, pw, confidence_h, AXIS)
        tw, th, _ = _text_size("confidence", TICK_SCALE)
        if px - 7 - tw >= 0:
            _put_text(img, "confidence", (px - 7 - tw, sy + (confidence_h + th) // 2),
                      TICK_SCALE)
    return img


def write_png(img: np.ndarray, path: str) -> None:
    """Writes a BGR image as PNG; OSError if it cannot be written."""
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"PNG encoding failed for {path}")
    with open(path, "wb") as f:
        f.write(png.tobytes())


def captioned_frame(rgb: np.ndarray, lines: Sequence[Tuple[str, Tuple[int, int, int]]],
                    bar: Optional[float], size: int = 384) -> np.ndarray:
    """One video frame (model/plot.h CaptionedFrame): the RGB camera image
    scaled up to size x size (nearest), a bar across its top filled to `bar`
    in [0, 1] (none for None or NaN) and the (text, BGR colour) lines under
    it. BGR, size wide and size + 20 * len(lines) + 12 tall."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    big = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((size + 20 * len(lines) + 12, size, 3), 255, dtype=np.uint8)
    canvas[:size, :size] = big
    for i, (text, colour) in enumerate(lines):
        cv2.putText(canvas, text, (6, size + 16 + 20 * i), FONT, 0.42, colour, 1, cv2.LINE_AA)
    if _finite(bar):
        r = min(max(float(bar), 0.0), 1.0)
        canvas[0:8, 0:size] = (220, 220, 220)
        canvas[0:8, 0:int(size * r)] = (60, 160, 60)
    return canvas
