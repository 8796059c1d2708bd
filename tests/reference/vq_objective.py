"""PyTorch reference of T2M-GPT's VQ-VAE training step, written from T2M_GPT_SPEC.md 1.3 and 6.1 (train_vq.py's
loop and utils/losses.py's ReConsLoss), not from the JAX code. Test oracle only.

The quantizer's first-forward init and EMA / code-reset update are ReferenceVQVAE's (tests/reference/vq.py),
run in train mode.
"""

import torch
import torch.nn.functional as F

_LOSSES = {"l1_smooth": F.smooth_l1_loss, "l1": F.l1_loss, "l2": F.mse_loss}


def vq_loss(model, x_btc, position_dims, commit=0.02, loss_vel=0.5, recons_loss="l1_smooth"):
    """loss_motion + commit * loss_commit + loss_vel * loss_vel_term, as the training loop sums them.

    ReConsLoss compares [..., :motion_dim] (the whole vector for 263) and forward_vel the position slice; here
    the position dims are given explicitly, as a 310-d body needs its own slice.
    """
    model.train()
    criterion = _LOSSES[recons_loss]
    pred, loss_commit, perplexity, _, _ = model(x_btc)
    loss_motion = criterion(pred, x_btc)
    dims = torch.as_tensor(position_dims, dtype=torch.long)
    loss_position = criterion(pred[..., dims], x_btc[..., dims])
    loss = loss_motion + commit * loss_commit + loss_vel * loss_position
    return loss, {"recon": loss_motion, "commit": loss_commit, "position": loss_position, "perplexity": perplexity}


def adamw(model, lr, betas, weight_decay, eps=1e-8):
    """torch.optim.AdamW over every parameter, as train_vq.py and utils_model.initial_optim('all') build it."""
    return torch.optim.AdamW(model.parameters(), lr=lr, betas=betas, weight_decay=weight_decay, eps=eps)


def scripted_learning_rates(num_updates, lr, warm_up_iter, milestones, gamma):
    """The rate of each update when train_vq.py's loops drive a torch AdamW: the warm-up loop (it = 1 ..
    warm_up_iter - 1, lr * (it + 1) / (warm_up_iter + 1) set by hand), then the main loop stepping MultiStepLR
    after every update. Read back from a real optimizer and scheduler, so torch's own rules decide."""
    parameter = torch.nn.Parameter(torch.zeros(1))
    optimizer = torch.optim.AdamW([parameter], lr=lr)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=list(milestones), gamma=gamma)
    rates = []
    for it in range(1, warm_up_iter):
        if len(rates) == num_updates:
            return rates
        for group in optimizer.param_groups:
            group["lr"] = lr * (it + 1) / (warm_up_iter + 1)
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
    while len(rates) < num_updates:
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    return rates


def update(model, optimizer, loss, lr, grad_clip=None):
    """backward, optional clip_grad_norm_, one optimizer step at `lr`; returns {name: grad} before clipping."""
    optimizer.zero_grad()
    loss.backward()
    grads = {name: p.grad.detach().clone() for name, p in model.named_parameters() if p.grad is not None}
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    for group in optimizer.param_groups:
        group["lr"] = lr
    optimizer.step()
    return grads
