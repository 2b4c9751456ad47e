"""Deep fusion: bidirectional image-text cross-attention (GLIP's `BiMultiHeadAttention`, one score matrix both ways).

Image locations read the prompt's tokens and tokens read the image, so region features become prompt-aware before
the head scores them against words. Residuals carry learned layer scales (GLIP's gamma) that start small, so the
detector begins as a plain dense detector and learns how much to listen to the text.
"""

from __future__ import annotations

from pointglip_data.errors import require

torch = require("torch", "detector")
nn = torch.nn


class BiAttention(nn.Module):
    """One bidirectional cross-attention layer over flattened image features and token features.

    `image` (B, N, D) and `text` (B, T, D) with `text_mask` (B, T) True for real tokens -> updated (image, text).
    """

    def __init__(self, dim: int, heads: int, init_scale: float = 0.1) -> None:
        super().__init__()
        self.heads = heads
        self.head_dim = dim // heads
        self.norm_image = nn.LayerNorm(dim)
        self.norm_text = nn.LayerNorm(dim)
        self.q_image = nn.Linear(dim, dim)
        self.k_text = nn.Linear(dim, dim)
        self.v_image = nn.Linear(dim, dim)
        self.v_text = nn.Linear(dim, dim)
        self.out_image = nn.Linear(dim, dim)
        self.out_text = nn.Linear(dim, dim)
        self.gamma_image = nn.Parameter(torch.full((dim,), init_scale))
        self.gamma_text = nn.Parameter(torch.full((dim,), init_scale))

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.heads, self.head_dim).transpose(1, 2)  # (B, h, n, dh)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:
        b, h, n, dh = x.shape
        return x.transpose(1, 2).reshape(b, n, h * dh)

    def forward(self, image: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor):
        img_n, txt_n = self.norm_image(image), self.norm_text(text)
        q = self._split(self.q_image(img_n))
        k = self._split(self.k_text(txt_n))
        scores = (q @ k.transpose(-1, -2)) * self.head_dim**-0.5  # (B, h, N, T)
        # Clamp as GLIP does: keeps exp() finite in either softmax direction.
        scores = scores.clamp(-50.0, 50.0)
        pad = ~text_mask[:, None, None, :]
        attn_image = scores.masked_fill(pad, float("-inf")).softmax(dim=-1)  # image rows read tokens
        attn_text = scores.transpose(-1, -2).softmax(dim=-1)  # token rows read image locations
        image_delta = self._merge(attn_image @ self._split(self.v_text(txt_n)))
        text_delta = self._merge(attn_text @ self._split(self.v_image(img_n)))
        image = image + self.gamma_image * self.out_image(image_delta)
        text = text + self.gamma_text * self.out_text(text_delta)
        return image, text


class Fusion(nn.Module):
    """A stack of `BiAttention` layers applied to every pyramid level at once (levels flattened and joined)."""

    def __init__(self, dim: int, heads: int, layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(BiAttention(dim, heads) for _ in range(layers))

    def forward(self, levels: list[torch.Tensor], text: torch.Tensor, text_mask: torch.Tensor):
        """levels: [(B, D, H_l, W_l)], text (B, T, D) -> (fused levels, fused text)."""
        if not self.layers:
            return levels, text
        shapes = [lvl.shape[-2:] for lvl in levels]
        flat = torch.cat([lvl.flatten(2).transpose(1, 2) for lvl in levels], dim=1)  # (B, N, D)
        for layer in self.layers:
            flat, text = layer(flat, text, text_mask)
        out, start = [], 0
        for h, w in shapes:
            n = h * w
            out.append(flat[:, start : start + n].transpose(1, 2).reshape(flat.shape[0], -1, h, w))
            start += n
        return out, text
