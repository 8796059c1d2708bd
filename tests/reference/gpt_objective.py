"""PyTorch reference of the body GPT's training loss, written from T2M_GPT_SPEC.md 3.2-3.3 (dataset_TM_train's
sequences, train_t2m_trans.py's corruption and per-sample loss) and, for the windowed mode, from its
definition in docs/TRAINING.md. Test oracle only: every random choice comes in as a given plan.
"""

import torch
import torch.nn.functional as F


def target_sequence(row, length, offset, num_vq, block_size, has_end=True):
    """The dataset's id row for the tokens row[offset:length]: tokens + END + PAD... when they fit in the block
    (len + 1 < block_size), tokens + END otherwise; a window longer than the block keeps its first
    block_size ids. A row without an end (a crop of a longer motion) gets PAD where END would be."""
    tokens = [int(t) for t in row[offset:length]]
    end, pad = (num_vq if has_end else num_vq + 1), num_vq + 1
    if len(tokens) + 1 < block_size:
        ids = tokens + [end] + [pad] * (block_size - 1 - len(tokens))
    else:
        ids = tokens + [end]
    return ids[:block_size]


def gpt_loss(model, cond, rows, plan, num_vq, block_size):
    """(loss, hits, positions) with the original's loop: loss = sum_i CE(pred_i[a_i:b_i], target_i[a_i:b_i]) / B.

    `plan`: numpy arrays length, offset, context, has_end, keep, random, drop_caption per row. a_i = context_i
    (0 in the published objective), b_i = the END position + 1 (len + 1 there), or the last code + 1 in a
    row without END, clipped to the block. Inputs are target[:, :-1] with the corruption
    mask * input + (1 - mask) * random, as the script combines them; dropped captions are zero vectors.
    """
    lengths, offsets, contexts, has_end = plan["length"], plan["offset"], plan["context"], plan["has_end"]
    keep, random_ids, drop_caption = plan["keep"], plan["random"], plan["drop_caption"]
    batch = len(rows)
    target = torch.tensor([target_sequence(rows[i], lengths[i], offsets[i], num_vq, block_size, bool(has_end[i]))
                           for i in range(batch)])
    input_index = target[:, :-1]
    mask = torch.tensor(keep).to(torch.int64)
    a_indices = mask * input_index + (1 - mask) * torch.tensor(random_ids).to(torch.int64)
    cond = torch.as_tensor(cond) * (1.0 - torch.tensor(drop_caption).float())[:, None]
    cls_pred = model(a_indices, cond)
    loss, hits, positions = 0.0, 0, 0
    for i in range(batch):
        stop = int(lengths[i]) - int(offsets[i]) + (1 if has_end[i] else 0)
        start, stop = int(contexts[i]), min(stop, block_size)
        loss = loss + F.cross_entropy(cls_pred[i][start:stop], target[i][start:stop]) / batch
        hits += int((cls_pred[i][start:stop].argmax(-1) == target[i][start:stop]).sum())
        positions += stop - start
    return loss, hits, positions
