"""The validation plot's titles fit its width: one log's column with eight fitted values."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from bench.identify.plot import _wrap  # noqa: E402

VALUES = {"upper.f_q": 7.50017, "upper.xi": 0.0300061, "suspension.ks": 16004.2,
          "valve.base_xi_compression": 0.299927, "valve.base_xi_extension": 0.89986,
          "suspension.xi_compression": 0.41234, "suspension.xi_extension": 0.90123,
          "tire.kp": 249972.4}


def test_a_long_title_is_wrapped_inside_one_column_and_keeps_names_with_values():
    title = "bench-identify: " + ", ".join(f"{k}\u00a0{v:.4g}" for k, v in VALUES.items())
    fig = plt.figure(figsize=(5.5, 2.0))
    try:
        unwrapped = fig.text(0.5, 0.2, title, fontsize=9, ha="center")
        text = fig.suptitle(_wrap(title, 5.5, 9), fontsize=9)
        fig.canvas.draw()
        assert unwrapped.get_window_extent().width > fig.bbox.width  # (the case to wrap)
        assert text.get_window_extent().width <= fig.bbox.width
    finally:
        plt.close(fig)
    lines = _wrap(title, 5.5, 9).split("\n")
    assert len(lines) >= 3
    for k, v in VALUES.items():  # each name and its value on one line
        assert any(f"{k}\u00a0{v:.4g}" in ln for ln in lines), k
