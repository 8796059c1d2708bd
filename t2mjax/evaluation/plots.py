"""The report's plots (matplotlib, PNG): root error and accuracy against the number of constrained frames.

One line per system: the mean over the cases whose number of constrained frames falls in each bin (bins
doubling in width, so that 2 keyframes and 300 trajectory frames share one axis), over a faint scatter of the
cases themselves.
"""

import pathlib

import numpy as np

BIN_EDGES = (1, 2, 3, 5, 9, 17, 33, 65, 129, 257, 513)  # [edge_i, edge_i+1) constrained frames
PLOTS = {"root_error_cm": ("2D root error (cm)", "root_error_vs_constrained_frames.png"),
         "acc_10cm": ("accuracy within 10 cm", "accuracy_vs_constrained_frames.png")}


def _pyplot():
    try:
        import matplotlib
    except ModuleNotFoundError:
        raise ValueError("plots: need matplotlib (pip install 't2mjax[render]'), or pass --no-plots") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def binned_means(counts, values):
    """(bin centres, means) over the BIN_EDGES bins that hold at least one case."""
    counts, values = np.asarray(counts), np.asarray(values, np.float64)
    centres, means = [], []
    for low, high in zip(BIN_EDGES[:-1], BIN_EDGES[1:]):
        inside = (counts >= low) & (counts < high)
        if inside.any():
            centres.append(float(np.sqrt(low * (high - 1))) if high - 1 > low else float(low))
            means.append(float(values[inside].mean()))
    return np.array(centres), np.array(means)


def write_plots(records, variants, directory):
    """Write the PLOTS under `directory` (created); returns their paths."""
    plt = _pyplot()
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for metric, (label, filename) in PLOTS.items():
        figure, axes = plt.subplots(figsize=(7.0, 4.2), dpi=120)
        for index, variant in enumerate(variants):
            mine = [record for record in records if record["system"] == variant]
            counts = [record["constrained_frames"] for record in mine]
            values = [record[metric] for record in mine]
            colour = f"C{index % 10}"
            axes.scatter(counts, values, s=6, alpha=0.2, color=colour, linewidths=0)
            centres, means = binned_means(counts, values)
            cleaned = variant.endswith("+cleanup")  # dashed and hollow: it often lies on its raw system's line
            axes.plot(centres, means, marker="o", color=colour, label=variant, linestyle="--" if cleaned else "-",
                      markerfacecolor="none" if cleaned else colour)
        axes.set_xscale("log")
        axes.set_xlabel("constrained frames per case")
        axes.set_ylabel(label)
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize=8)
        figure.tight_layout()
        path = directory / filename
        figure.savefig(path)
        plt.close(figure)
        paths.append(path)
    return paths
