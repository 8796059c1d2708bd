"""PyTorch reference VQ-VAE, written from ../shared/docs/T2M_GPT_SPEC.md section 1 (not from the JAX code).

Test oracle only. Layout [B, C, T] inside, as torch convs want; the public helpers take and return
[B, T, C] like the JAX side. `ReferenceVQVAE().state_dict()` carries the spec's key names (`vqvae.` prefix,
HumanVQVAE wrapping VQVAE_251) and shapes.
"""

import math

import torch
from torch import nn
import torch.nn.functional as F


def _activation(name):
    return {"relu": nn.ReLU(), "silu": nn.SiLU(), "gelu": nn.GELU()}[name]


class ResConv1DBlock(nn.Module):
    # Spec 1.2: norm1 -> act -> conv1 (k3, pad = dil = d) -> norm2 -> act -> conv2 (k1) -> + input.
    def __init__(self, width, dilation, activation):
        super().__init__()
        self.norm1 = nn.Identity()
        self.activation1 = _activation(activation)
        self.conv1 = nn.Conv1d(width, width, kernel_size=3, stride=1, padding=dilation, dilation=dilation)
        self.norm2 = nn.Identity()
        self.activation2 = _activation(activation)
        self.conv2 = nn.Conv1d(width, width, kernel_size=1)

    def forward(self, x):
        y = self.conv1(self.activation1(self.norm1(x)))
        y = self.conv2(self.activation2(self.norm2(y)))
        return y + x


class Resnet1D(nn.Module):
    # dilation growth**d for d = 0..depth-1, then reversed: .model.0 has the largest.
    def __init__(self, width, depth, growth, activation):
        super().__init__()
        dilations = [growth**d for d in range(depth)]
        dilations.reverse()
        self.model = nn.Sequential(*[ResConv1DBlock(width, d, activation) for d in dilations])

    def forward(self, x):
        return self.model(x)


class Encoder(nn.Module):
    def __init__(self, input_width, code_dim, down_t, stride_t, width, depth, growth, activation):
        super().__init__()
        layers = [nn.Conv1d(input_width, width, 3, 1, 1), nn.ReLU()]
        for _ in range(down_t):
            layers.append(
                nn.Sequential(
                    nn.Conv1d(width, width, 2 * stride_t, stride_t, stride_t // 2),
                    Resnet1D(width, depth, growth, activation),
                )
            )
        layers.append(nn.Conv1d(width, code_dim, 3, 1, 1))
        self.model = nn.Sequential(*layers)

    def forward(self, x):
        return self.model(x)


class Decoder(nn.Module):
    def __init__(self, input_width, code_dim, down_t, width, depth, growth, activation):
        super().__init__()
        layers = [nn.Conv1d(code_dim, width, 3, 1, 1), nn.ReLU()]
        for _ in range(down_t):
            layers.append(
                nn.Sequential(
                    Resnet1D(width, depth, growth, activation),
                    nn.Upsample(scale_factor=2, mode="nearest"),
                    nn.Conv1d(width, width, 3, 1, 1),
                )
            )
        layers += [nn.Conv1d(width, width, 3, 1, 1), nn.ReLU(), nn.Conv1d(width, input_width, 3, 1, 1)]
        self.model = nn.Sequential(*layers)

    def forward(self, x):
        return self.model(x)


def _candidate_rows(x, nb_code, generator):
    """Spec 1.3: first nb_code rows; with fewer rows, tile ceil(K/N) times and add N(0, 0.01/sqrt(D)) noise."""
    count, dim = x.shape
    if count >= nb_code:
        return x[:nb_code]
    tiled = x.repeat(math.ceil(nb_code / count), 1)
    noise = torch.randn(tiled.shape, generator=generator, dtype=x.dtype) * (0.01 / math.sqrt(dim))
    return (tiled + noise)[:nb_code]


class QuantizeEMAReset(nn.Module):
    def __init__(self, nb_code, code_dim, mu, generator=None):
        super().__init__()
        self.nb_code, self.code_dim, self.mu = nb_code, code_dim, mu
        self.register_buffer("codebook", torch.zeros(nb_code, code_dim))
        self.init = False  # not saved, like code_sum and code_count
        self.code_sum = None
        self.code_count = None
        self.generator = generator

    def ids(self, flat):
        table = self.codebook
        dist = (flat**2).sum(-1, keepdim=True) - 2 * flat @ table.t() + (table**2).sum(-1)[None, :]
        return dist.argmin(-1)

    def forward(self, flat):
        if self.training and not self.init:
            self.codebook = _candidate_rows(flat.detach(), self.nb_code, self.generator)
            self.code_sum = self.codebook.clone()
            self.code_count = torch.ones(self.nb_code)
            self.init = True
        ids = self.ids(flat)
        quantized = self.codebook[ids]
        counts = torch.bincount(ids, minlength=self.nb_code).to(flat.dtype)
        if self.training:
            with torch.no_grad():
                onehot = F.one_hot(ids, self.nb_code).to(flat.dtype).t()  # K, N
                rand = _candidate_rows(flat.detach(), self.nb_code, self.generator)
                self.code_sum = self.mu * self.code_sum + (1.0 - self.mu) * (onehot @ flat.detach())
                self.code_count = self.mu * self.code_count + (1.0 - self.mu) * counts
                used = (self.code_count >= 1.0).to(flat.dtype)[:, None]
                self.codebook = used * (self.code_sum / self.code_count[:, None]) + (1.0 - used) * rand
        prob = counts / counts.sum()
        perplexity = torch.exp(-(prob * torch.log(prob + 1e-7)).sum())
        loss = F.mse_loss(flat, quantized.detach())
        return flat + (quantized - flat).detach(), ids, loss, perplexity


class Quantizer(nn.Module):
    """The `orig` quantizer: a trained embedding, loss ||z_q - sg z||^2 + 1.0 ||sg z_q - z||^2."""

    def __init__(self, nb_code, code_dim):
        super().__init__()
        self.nb_code = nb_code
        self.embedding = nn.Embedding(nb_code, code_dim)
        nn.init.uniform_(self.embedding.weight, -1.0 / nb_code, 1.0 / nb_code)

    def ids(self, flat):
        table = self.embedding.weight
        dist = (flat**2).sum(1, keepdim=True) + (table**2).sum(1) - 2 * flat @ table.t()
        return dist.argmin(1)

    def forward(self, flat):
        ids = self.ids(flat)
        quantized = self.embedding(ids)
        loss = ((quantized - flat.detach()) ** 2).mean() + 1.0 * ((quantized.detach() - flat) ** 2).mean()
        usage = F.one_hot(ids, self.nb_code).to(flat.dtype).mean(0)
        perplexity = torch.exp(-(usage * torch.log(usage + 1e-10)).sum())
        return flat + (quantized - flat).detach(), ids, loss, perplexity


class VQVAE251(nn.Module):
    def __init__(self, input_width, nb_code, code_dim, width, depth, down_t, stride_t, growth, activation,
                 quantizer, mu, generator=None):
        super().__init__()
        self.code_dim = code_dim
        self.encoder = Encoder(input_width, code_dim, down_t, stride_t, width, depth, growth, activation)
        self.decoder = Decoder(input_width, code_dim, down_t, width, depth, growth, activation)
        if quantizer == "ema_reset":
            self.quantizer = QuantizeEMAReset(nb_code, code_dim, mu, generator)
        elif quantizer == "orig":
            self.quantizer = Quantizer(nb_code, code_dim)
        else:
            raise ValueError(quantizer)

    def table(self):
        return self.quantizer.codebook if isinstance(self.quantizer, QuantizeEMAReset) else self.quantizer.embedding.weight


class ReferenceVQVAE(nn.Module):
    """HumanVQVAE: the state-dict prefix `vqvae.` comes from this wrapper."""

    def __init__(self, input_width=263, nb_code=512, code_dim=512, width=512, depth=3, down_t=2, stride_t=2,
                 dilation_growth_rate=3, activation="relu", quantizer="ema_reset", mu=0.99, generator=None):
        super().__init__()
        self.vqvae = VQVAE251(input_width, nb_code, code_dim, width, depth, down_t, stride_t,
                              dilation_growth_rate, activation, quantizer, mu, generator)

    def _flat_latents(self, x_btc):
        z = self.vqvae.encoder(x_btc.permute(0, 2, 1))  # B, D, L
        batch, dim, tokens = z.shape
        return z.permute(0, 2, 1).reshape(batch * tokens, dim), batch, tokens

    @torch.no_grad()
    def encode(self, x_btc):
        flat, batch, tokens = self._flat_latents(x_btc)
        return self.vqvae.quantizer.ids(flat).reshape(batch, tokens)

    @torch.no_grad()
    def decode(self, ids_bn):
        codes = F.embedding(ids_bn, self.vqvae.table())  # B, N, D
        return self.vqvae.decoder(codes.permute(0, 2, 1)).permute(0, 2, 1)

    def forward(self, x_btc):
        """(reconstruction [B, T', C], commit loss, perplexity, ids [B, L], latents [B, L, D])."""
        flat, batch, tokens = self._flat_latents(x_btc)
        passed, ids, loss, perplexity = self.vqvae.quantizer(flat)
        codes = passed.reshape(batch, tokens, -1).permute(0, 2, 1)
        out = self.vqvae.decoder(codes).permute(0, 2, 1)
        return out, loss, perplexity, ids.reshape(batch, tokens), flat.reshape(batch, tokens, -1)
