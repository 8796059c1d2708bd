"""PyTorch Text2Motion_Transformer written from T2M_GPT_SPEC.md sections 2-3: the test oracle for t2mjax.gpt.

Attribute names and registration order follow the spec's state_dict listing (Appendix A), including the
unused learned `pos_embedding`, the per-block causal `attn.mask` buffer and the sinusoid stored as a
frozen parameter after the base blocks. `sample()` is the original's batch-1, uncached loop.
"""

import math

import torch
from torch import nn


class CausalCrossConditionalSelfAttention(nn.Module):
    def __init__(self, embed_dim, block_size, n_head, drop_out_rate=0.1):
        super().__init__()
        assert embed_dim % n_head == 0
        self.key = nn.Linear(embed_dim, embed_dim)
        self.query = nn.Linear(embed_dim, embed_dim)
        self.value = nn.Linear(embed_dim, embed_dim)
        self.attn_drop = nn.Dropout(drop_out_rate)
        self.resid_drop = nn.Dropout(drop_out_rate)
        self.proj = nn.Linear(embed_dim, embed_dim)
        self.register_buffer("mask", torch.tril(torch.ones(block_size, block_size)).view(1, 1, block_size, block_size))
        self.n_head = n_head

    def forward(self, x):
        batch, length, width = x.size()
        head_width = width // self.n_head

        def heads(linear):
            return linear(x).view(batch, length, self.n_head, head_width).transpose(1, 2)

        q, k, v = heads(self.query), heads(self.key), heads(self.value)
        att = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(head_width))
        att = att.masked_fill(self.mask[:, :, :length, :length] == 0, float("-inf"))
        att = self.attn_drop(torch.softmax(att, dim=-1))
        y = (att @ v).transpose(1, 2).contiguous().view(batch, length, width)
        return self.resid_drop(self.proj(y))


class Block(nn.Module):
    def __init__(self, embed_dim, block_size, n_head, drop_out_rate=0.1, fc_rate=4):
        super().__init__()
        self.ln1 = nn.LayerNorm(embed_dim)
        self.ln2 = nn.LayerNorm(embed_dim)
        self.attn = CausalCrossConditionalSelfAttention(embed_dim, block_size, n_head, drop_out_rate)
        self.mlp = nn.Sequential(
            nn.Linear(embed_dim, fc_rate * embed_dim),
            nn.GELU(),
            nn.Linear(fc_rate * embed_dim, embed_dim),
            nn.Dropout(drop_out_rate),
        )

    def forward(self, x):
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class PositionEmbedding(nn.Module):
    """Fixed 1-D sinusoid, sin on even and cos on odd columns, stored as a frozen (block_size, 1, D) parameter."""

    def __init__(self, block_size, embed_dim, dropout=0.0):
        super().__init__()
        position = torch.arange(block_size, dtype=torch.float32).unsqueeze(1)
        rate = torch.exp(torch.arange(0, embed_dim, 2).float() * (-math.log(10000.0) / embed_dim))
        table = torch.zeros(block_size, embed_dim)
        table[:, 0::2] = torch.sin(position * rate)
        table[:, 1::2] = torch.cos(position * rate)
        self.embed = nn.Parameter(table.unsqueeze(1), requires_grad=False)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x):
        # x is (B, S, D); the table is (S, 1, D), so add it position by position.
        return self.dropout(x + self.embed[: x.shape[1], 0].unsqueeze(0))


def _init_weights(module):
    if isinstance(module, (nn.Linear, nn.Embedding)):
        module.weight.data.normal_(mean=0.0, std=0.02)
        if isinstance(module, nn.Linear) and module.bias is not None:
            module.bias.data.zero_()
    elif isinstance(module, nn.LayerNorm):
        module.bias.data.zero_()
        module.weight.data.fill_(1.0)


class CrossCondTransBase(nn.Module):
    def __init__(self, num_vq, embed_dim, clip_dim, block_size, num_layers, n_head, drop_out_rate, fc_rate):
        super().__init__()
        self.tok_emb = nn.Embedding(num_vq + 2, embed_dim)
        self.cond_emb = nn.Linear(clip_dim, embed_dim)
        self.pos_embedding = nn.Embedding(block_size, embed_dim)  # never used in forward
        self.drop = nn.Dropout(drop_out_rate)  # never used in forward
        self.blocks = nn.Sequential(
            *[Block(embed_dim, block_size, n_head, drop_out_rate, fc_rate) for _ in range(num_layers)]
        )
        self.pos_embed = PositionEmbedding(block_size, embed_dim, 0.0)
        self.block_size = block_size
        self.apply(_init_weights)

    def forward(self, idx, clip_feature):
        if len(idx) == 0:
            x = self.cond_emb(clip_feature).unsqueeze(1)
        else:
            assert idx.shape[1] <= self.block_size
            x = torch.cat([self.cond_emb(clip_feature).unsqueeze(1), self.tok_emb(idx)], dim=1)
        return self.blocks(self.pos_embed(x))


class CrossCondTransHead(nn.Module):
    def __init__(self, num_vq, embed_dim, block_size, num_layers, n_head, drop_out_rate, fc_rate):
        super().__init__()
        self.blocks = nn.Sequential(
            *[Block(embed_dim, block_size, n_head, drop_out_rate, fc_rate) for _ in range(num_layers)]
        )
        self.ln_f = nn.LayerNorm(embed_dim)
        self.head = nn.Linear(embed_dim, num_vq + 1, bias=False)
        self.apply(_init_weights)

    def forward(self, x):
        return self.head(self.ln_f(self.blocks(x)))


class Text2Motion_Transformer(nn.Module):  # noqa: N801 (the original's name)
    def __init__(self, num_vq=1024, embed_dim=512, clip_dim=512, block_size=16, num_layers=2, n_head=8,
                 drop_out_rate=0.1, fc_rate=4):
        super().__init__()
        self.trans_base = CrossCondTransBase(
            num_vq, embed_dim, clip_dim, block_size, num_layers, n_head, drop_out_rate, fc_rate
        )
        self.trans_head = CrossCondTransHead(num_vq, embed_dim, block_size, num_layers, n_head, drop_out_rate, fc_rate)
        self.block_size = block_size
        self.num_vq = num_vq

    def forward(self, idxs, clip_feature):
        return self.trans_head(self.trans_base(idxs, clip_feature))

    @torch.no_grad()
    def sample(self, clip_feature, if_categorial=False, generator=None):
        """The original's loop: batch 1, the whole prefix recomputed each step, END ends it.

        Returns a (1, n) LongTensor without END; raises if END comes first (the original fails there too).
        """
        assert clip_feature.shape[0] == 1, "sample() is batch-1 only"
        xs = None
        for k in range(self.block_size):
            x = [] if k == 0 else xs
            logits = self.forward(x, clip_feature)[:, -1, :]
            probs = torch.softmax(logits, dim=-1)
            if if_categorial:
                idx = torch.multinomial(probs, 1, generator=generator)
            else:
                _, idx = torch.topk(probs, k=1, dim=-1)
            if idx.item() == self.num_vq:
                if xs is None:
                    raise ValueError("END sampled at the first step: no tokens")
                break
            xs = idx if k == 0 else torch.cat((xs, idx), dim=1)
            if k == self.block_size - 1:
                return xs[:, :-1]
        return xs


def from_config(cfg):
    """The reference model in eval mode for a t2mjax GPTConfig (or anything with the same fields)."""
    model = Text2Motion_Transformer(
        num_vq=cfg.num_vq, embed_dim=cfg.embed_dim, clip_dim=cfg.clip_dim, block_size=cfg.block_size,
        num_layers=cfg.num_layers, n_head=cfg.n_head, fc_rate=cfg.fc_rate,
    )
    return model.eval()


@torch.no_grad()
def randomize_(model, seed, weight_std=0.02):
    """Fill every trained tensor with seeded noise (biases and LayerNorms too, so their mapping is tested).

    A larger `weight_std` sharpens the logits, so greedy argmax margins are far from float rounding.
    The sinusoid and the masks are left as built.
    """
    generator = torch.Generator().manual_seed(seed)
    for name, tensor in model.named_parameters():
        if name == "trans_base.pos_embed.embed":
            continue
        noise = torch.randn(tensor.shape, generator=generator)
        if ".ln" in name and name.endswith(".weight"):
            tensor.copy_(1.0 + 0.1 * noise)
        elif name.endswith(".bias"):
            tensor.copy_(0.05 * noise)
        else:
            tensor.copy_(weight_std * noise)
    return model


def state_dict_numpy(model):
    return {key: value.detach().cpu().numpy() for key, value in model.state_dict().items()}
