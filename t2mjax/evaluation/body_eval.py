"""The body evaluator inside `t2mjax eval`: embed every system's delivered clips, then the body-fidelity table.

Axis letters: B rows, F frames, N motions, E embedding.

BodyCollector is runner.evaluate's `collect` hook: each chunk's output (valid frames only) is embedded as it
comes, so no clip is kept except those of the cases asked for the animation grid. The references are the
dataset's own ground-truth clips: the held-out split (test) and the training split; FID of a system is against
the held-out clips, and FID(training clips, held-out clips) is its floor (two sets of real motion).
"""

import pathlib

import numpy as np

from t2mjax.evaluation import body_fidelity, gif_grid, labels as labels_io

NOT_SCORED = float("nan")  # a reference set's own accuracy is the evaluator's, given in the text
METRICS = {  # name -> (table label, format)
    "content_accuracy": ("content acc", "{:.3f}"),
    "style_accuracy": ("style acc", "{:.3f}"),
    "fid": ("FID vs held-out GT", "{:.2f}"),
    "diversity": ("diversity", "{:.2f}"),
    "multimodality": ("multimodality", "{:.2f}"),
}


class BodyCollector:
    """Embeddings and logits per variant and case index; the clips of `keep_ids` kept whole (for the gifs)."""

    def __init__(self, evaluator, cases, keep_ids=()):
        self.evaluator, self.cases, self.keep_ids = evaluator, cases, set(keep_ids)
        self.outputs, self.kept = {}, {}

    def __call__(self, variant, indices, features_BF369, valid_B):
        motions = [np.asarray(features_BF369[row, :max(int(valid_B[row]), 2)]) for row in range(len(indices))]
        embedding, content, style = body_fidelity.embed(self.evaluator, motions)
        store = self.outputs.setdefault(variant, {})
        for row, index in enumerate(indices):
            store[index] = (embedding[row], content[row], style[row])
            if self.cases[index].id in self.keep_ids:
                self.kept[(variant, self.cases[index].id)] = motions[row]


def reference_embeddings(evaluator, dataset, split):
    """(embeddings [N, E], content labels, style labels) of the non-mirrored clips of `split`."""
    positions = [p for p in dataset.positions(split, min_frames=2) if dataset.clips[p].get("mirror_of") is None]
    found = labels_io.require_labels(dataset, [dataset.clips[p]["id"] for p in positions])
    embedding, _, _ = body_fidelity.embed(evaluator, [np.asarray(dataset.features(p)) for p in positions])
    ids = [dataset.clips[p]["id"] for p in positions]
    return embedding, [found[i][0] for i in ids], [found[i][1] for i in ids]


def body_rows(collector, cases, case_labels, held_out, training):
    """{row name: {"cases": n, metric: value}}: one row per variant, then the two ground-truth reference sets
    (held_out, training: reference_embeddings). case_labels: clip id -> (content, style)."""
    cfg = collector.evaluator.config
    rows = {}
    for variant, store in collector.outputs.items():
        order = sorted(store)
        embedding = np.stack([store[i][0] for i in order])
        contents = [case_labels[cases[i].clip][0] for i in order]
        styles = [case_labels[cases[i].clip][1] for i in order]
        rows[variant] = {
            "cases": len(order),
            "content_accuracy": body_fidelity.accuracy(np.stack([store[i][1] for i in order]), cfg.contents, contents),
            "style_accuracy": body_fidelity.accuracy(np.stack([store[i][2] for i in order]), cfg.styles, styles),
            "fid": body_fidelity.fid(embedding, held_out[0]),
            "diversity": body_fidelity.diversity(embedding),
            "multimodality": body_fidelity.multimodality(embedding, [f"{c}/{s}" for c, s in zip(contents, styles)])}
    for name, (embedding, contents, styles) in (("ground truth: held-out clips (test)", held_out),
                                                ("ground truth: training clips (train)", training)):
        rows[name] = {"cases": len(embedding), "content_accuracy": NOT_SCORED, "style_accuracy": NOT_SCORED,
                      "fid": body_fidelity.fid(embedding, held_out[0]),
                      "diversity": body_fidelity.diversity(embedding),
                      "multimodality": body_fidelity.multimodality(
                          embedding, [f"{c}/{s}" for c, s in zip(contents, styles)])}
    return rows


def rows_json(rows):
    """The rows with NOT_SCORED as None (JSON has no NaN)."""
    return {name: {key: (None if value != value else value) for key, value in row.items()}
            for name, row in rows.items()}


def body_table(rows):
    labels = [label for label, _ in METRICS.values()]
    lines = ["| system | motions | " + " | ".join(labels) + " |", "|---" * (len(labels) + 2) + "|"]
    for name, row in rows.items():
        cells = ["–" if row[m] != row[m] else fmt.format(row[m]) for m, (_, fmt) in METRICS.items()]
        lines.append(f"| {name} | {row['cases']} | " + " | ".join(cells) + " |")
    return lines


def report_lines(rows, evaluator):
    """The report's body-fidelity section (Markdown lines)."""
    meta = evaluator.meta
    held = meta.get("held_out", {})
    own = (f"on its held-out ground truth ({held.get('clips_count', '?')} test clips): content "
           f"{held['clips']['content']:.3f}, style {held['clips']['style']:.3f} per clip; content "
           f"{held['windows']['content']:.3f}, style {held['windows']['style']:.3f} per window"
           if "clips" in held else "(no held-out accuracy recorded in its meta)")
    floor = rows["ground truth: training clips (train)"]["fid"]
    return ["## Body fidelity (trained evaluator)", "",
            f"Evaluator: {evaluator.path} (1-D conv encoder over {evaluator.config.window}-frame windows, root "
            f"removed; CARD.md there). Its own accuracy {own}.", "",
            "A motion's embedding and logits are the means over its windows; accuracy is against the labels of the "
            "clip the case was drawn from; FID is against the held-out ground-truth clips; the **FID floor** (two "
            f"sets of real motion: training vs held-out clips) is **{floor:.2f}**. Diversity: mean distance of 200 "
            "random pairs; multimodality: mean distance of 20 random pairs within a content x style cell, averaged "
            "over the cells (MDM's definitions).", "", *body_table(rows), ""]


def prepare(evaluator_dir, dataset, cases, gif_count=0):
    """(collector, case labels by clip id, None), or (None, None, the error) when the cases' clips lack labels:
    the caller then runs the path metrics alone and reports the error. evaluator_dir "default": the shipped one."""
    evaluator = body_fidelity.load(None if evaluator_dir == "default" else evaluator_dir)
    try:
        case_labels = labels_io.require_labels(dataset, [case.clip for case in cases])
    except ValueError as error:
        return None, None, str(error)
    return BodyCollector(evaluator, cases, gif_grid.pick_cases(cases, case_labels, gif_count)), case_labels, None


def finish(collector, case_labels, cases, dataset, out_dir):
    """(report lines, rows) of the body section; the gifs of the kept cases written under OUT_DIR/gifs/."""
    held_out = reference_embeddings(collector.evaluator, dataset, "test")
    training = reference_embeddings(collector.evaluator, dataset, "train")
    if len(held_out[0]) < 2 or len(training[0]) < 2:
        raise ValueError(f"dataset {dataset.directory}: FID needs at least 2 clips in each of the test and train "
                         f"splits (found {len(held_out[0])} and {len(training[0])})")
    rows = body_rows(collector, cases, case_labels, held_out, training)
    lines = report_lines(rows, collector.evaluator)
    by_id = {case.id: case for case in cases}
    gif_ids = list(dict.fromkeys(case_id for _, case_id in collector.kept))
    if gif_ids:
        lines += ["## Side views", "",
                  "Each gif: the ground truth (gt) beside each system on the same case (caption and waypoints), side "
                  f"view, the first {gif_grid.GIF_SECONDS:g} s.", ""]
    for case_id in gif_ids:
        clips = {variant: clip for (variant, kept_id), clip in collector.kept.items() if kept_id == case_id}
        path = gif_grid.write_grid(pathlib.Path(out_dir) / "gifs", by_id[case_id], clips, float(dataset.fps))
        lines += [f"- `{case_id}` ({by_id[case_id].mode}): \"{by_id[case_id].caption}\"", "",
                  f"  ![{case_id}](gifs/{path.name})", ""]
    return lines, rows
