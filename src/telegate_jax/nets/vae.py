"""Transformer VAE motion prior: 5 past reference frames -> a latent guess of the future.

The 5 frames are the paper's sparse history m_{t-20}, m_{t-10}, m_{t-5}, m_{t-1}, m_t
(`motion.library.HISTORY_OFFSETS`, clamped at the clip's start).

Encoder E_phi (paper Table "VAE"): each history frame m (70) is projected to d_model 256,
a learned [CLS] token is prepended, learned position embeddings are added, 3 pre-LN
Transformer encoder layers (8 heads, feed-forward 512) run over the 6 tokens, and the
[CLS] output goes through an MLP to (mu, log sigma) in R^32.

Decoder D_psi: z -> MLP -> 3 tokens of width 256 (+ position embeddings) -> 3 Transformer
layers -> per-token linear head -> the 3 future frames m_{t+5}, m_{t+10}, m_{t+20}.

Inputs and targets are the *normalised* reference frames (the trainer's running
normaliser), so the reconstruction MSE weighs every feature alike.

Compute dtype (`dtype`, the config's `vae_dtype`): `float32`, or `bfloat16` for the
activations and matmul inputs (mixed precision: parameters, LayerNorm statistics, the
softmax and the outputs stay float32, so the loss, the optimiser and the deployment see
float32). bfloat16 halves the memory traffic of the VAE's elementwise work -- most of its
learning time on a GPU -- and runs its matmuls on bf16 tensor cores.

Losses (per sample): recon = mean over the 3 x 70 entries of (pred - target)^2;
KL(N(mu, sigma^2) || N(0, I)) = 0.5 * sum_d (mu^2 + sigma^2 - 1 - 2 log sigma).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

LATENT_DIM = 32
# log sigma is clipped to keep exp() finite early in training, and starts at -1 (sigma
# 0.37: the latent's noise starts small, so it perturbs the actor little); the paper
# specifies neither
LOG_SIGMA_MIN, LOG_SIGMA_MAX = -5.0, 2.0


def broadcast_attention(query, key, value, bias=None, mask=None, **_):
    """Softmax attention as flax's `dot_product_attention` computes it (no mask, no dropout),
    with the two token contractions written as broadcast products and sums: over 3-6 tokens
    they are ~0.1 % of the layer's FLOPs, and as elementwise work XLA can fuse them instead
    of launching batched 6 x 32 x 6 matmuls. (..., q, h, d), (..., k, h, d) -> (..., q, h, d)."""
    if bias is not None or mask is not None:
        raise ValueError("broadcast_attention takes no bias or mask")
    query = query / jnp.sqrt(query.shape[-1]).astype(query.dtype)
    scores = jnp.sum(query[..., :, None, :, :] * key[..., None, :, :, :], axis=-1)  # (..., q, k, h)
    weights = jax.nn.softmax(scores.astype(jnp.float32), axis=-2).astype(value.dtype)
    return jnp.sum(weights[..., None] * value[..., None, :, :, :], axis=-3)


ATTENTION = {"einsum": nn.dot_product_attention, "broadcast": broadcast_attention}


def attention_for_backend(name: str, backend: str | None = None) -> str:
    """`auto`: `broadcast` on a GPU (~3 % off a training update there) and `einsum`
    elsewhere (the same speed on a CPU, where XLA compiles the broadcast form ~2.5x
    slower: bench/README.md section 3); any other name as given."""
    if name != "auto":
        return name
    return "broadcast" if (backend or jax.default_backend()) == "gpu" else "einsum"
DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str):
    if name not in DTYPES:
        raise ValueError(f"vae_dtype {name!r}: expected one of {sorted(DTYPES)}")
    return DTYPES[name]


class TransformerLayer(nn.Module):
    d_model: int = 256
    num_heads: int = 8
    ff_dim: int = 512
    attention: str = "einsum"  # ATTENTION: the same function, two ways to compute it
    dtype: str = "float32"     # DTYPES: the activations' dtype

    @nn.compact
    def __call__(self, x, first_only=False):
        """(..., tokens, d) -> (..., tokens, d); `first_only`: just the first token's output
        (..., 1, d), the same values, with every token still a key and value: the encoder's
        last layer feeds only [CLS] on, so its queries, projection and feed-forward for the
        other 5 tokens are wasted work (~20 % of the encoder's FLOPs)."""
        dtype = compute_dtype(self.dtype)
        h = nn.LayerNorm(dtype=dtype)(x)
        query = h[..., :1, :] if first_only else h
        x = (x[..., :1, :] if first_only else x) + nn.MultiHeadDotProductAttention(
            num_heads=self.num_heads, qkv_features=self.d_model, dtype=dtype,
            force_fp32_for_softmax=True, attention_fn=ATTENTION[self.attention])(query, h)
        h = nn.LayerNorm(dtype=dtype)(x)
        h = nn.Dense(self.d_model, dtype=dtype)(nn.gelu(nn.Dense(self.ff_dim, dtype=dtype)(h)))
        return x + h


class Encoder(nn.Module):
    d_model: int = 256
    num_heads: int = 8
    ff_dim: int = 512
    num_layers: int = 3
    latent_dim: int = LATENT_DIM
    attention: str = "einsum"
    last_layer_cls_only: bool = True  # False: the last layer computes every token (same mu, sigma)
    dtype: str = "float32"

    @nn.compact
    def __call__(self, history):  # (..., 5, 70)
        dtype = compute_dtype(self.dtype)
        tokens = nn.Dense(self.d_model, dtype=dtype)(history)
        cls = self.param("cls", nn.initializers.normal(0.02), (self.d_model,))
        cls = jnp.broadcast_to(cls.astype(dtype), tokens.shape[:-2] + (1, self.d_model))
        x = jnp.concatenate([cls, tokens], axis=-2)
        pos = self.param("pos", nn.initializers.normal(0.02), x.shape[-2:])
        x = x + pos.astype(dtype)
        for i in range(self.num_layers):
            last = i == self.num_layers - 1
            x = TransformerLayer(self.d_model, self.num_heads, self.ff_dim, self.attention, self.dtype)(
                x, first_only=last and self.last_layer_cls_only)
        h = nn.LayerNorm(dtype=dtype)(x[..., 0, :])
        h = nn.relu(nn.Dense(self.d_model, dtype=dtype)(h))
        # the latent's heads in float32: mu and sigma feed the policy and the KL
        mu = nn.Dense(self.latent_dim)(h.astype(jnp.float32))
        log_sigma = nn.Dense(self.latent_dim, kernel_init=nn.initializers.zeros,
                             bias_init=nn.initializers.constant(-1.0))(h.astype(jnp.float32))
        return mu, jnp.clip(log_sigma, LOG_SIGMA_MIN, LOG_SIGMA_MAX)


class Decoder(nn.Module):
    d_model: int = 256
    num_heads: int = 8
    ff_dim: int = 512
    num_layers: int = 3
    num_future: int = 3
    frame_dim: int = 70
    attention: str = "einsum"
    dtype: str = "float32"

    @nn.compact
    def __call__(self, z):  # (..., 32)
        dtype = compute_dtype(self.dtype)
        h = nn.relu(nn.Dense(self.d_model, dtype=dtype)(z))
        x = nn.Dense(self.num_future * self.d_model, dtype=dtype)(h)
        x = x.reshape(z.shape[:-1] + (self.num_future, self.d_model))
        x = x + self.param("pos", nn.initializers.normal(0.02), (self.num_future, self.d_model)).astype(dtype)
        for _ in range(self.num_layers):
            x = TransformerLayer(self.d_model, self.num_heads, self.ff_dim, self.attention, self.dtype)(x)
        # the prediction head in float32: the reconstruction MSE is taken on its output
        return nn.Dense(self.frame_dim)(nn.LayerNorm(dtype=dtype)(x).astype(jnp.float32))


class VAE(nn.Module):
    encoder: Encoder = Encoder()
    decoder: Decoder = Decoder()

    def __call__(self, history, eps):
        mu, log_sigma = self.encoder(history)
        z = mu + jnp.exp(log_sigma) * eps
        return mu, log_sigma, z, self.decoder(z)

    def encode(self, history):
        return self.encoder(history)

    def decode(self, z):
        return self.decoder(z)


def kl_divergence(mu, log_sigma):
    return 0.5 * jnp.sum(mu**2 + jnp.exp(2 * log_sigma) - 1.0 - 2 * log_sigma, axis=-1)


def reconstruction_loss(pred, target):
    return jnp.mean((pred - target) ** 2, axis=(-2, -1))


def sample_eps(key, shape):
    return jax.random.normal(key, shape + (LATENT_DIM,))
