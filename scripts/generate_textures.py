"""Writes the textures stereo matching needs (models/textures/*.png): band-limited random grey
patterns, seeded, so that every surface has detail at the scales SGBM matches. Run from the
repository root: .venv/bin/python scripts/generate_textures.py"""

from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parents[1] / "lbdrake" / "models" / "textures"


def pattern(h, w, blob_px, seed, tint, contrast=1.0):
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for scale, weight in ((blob_px, 1.0), (blob_px * 3, 0.6), (blob_px * 9, 0.4)):
        n = rng.standard_normal((h, w)).astype(np.float32)
        img += weight * cv2.GaussianBlur(n, (0, 0), scale)
    img = (img - img.mean()) / (img.std() + 1e-9)
    img = np.clip(0.5 + 0.18 * contrast * img, 0, 1)
    rgb = np.stack([img * t for t in tint[::-1]], axis=2)  # BGR
    return (255 * np.clip(rgb, 0, 1)).astype(np.uint8)


# Grey patterns: Drake's RenderEngineVtk multiplies the material's diffuse colour by the
# texture, so the models keep their colours (and Meshcat, which shows the diffuse colour).
TEXTURES = {
    # name: (height, width, blob size px, seed, RGB tint)
    "concrete": (128, 1024, 1.2, 1, (1.0, 1.0, 1.0)),  # long walls (stretched over each face)
    "asphalt": (256, 256, 1.2, 2, (1.0, 1.0, 1.0)),  # ground tiles
    "speckle": (128, 128, 1.0, 3, (1.0, 1.0, 1.0)),  # vehicles and small objects
}

if __name__ == "__main__":
    OUT.mkdir(exist_ok=True)
    for name, (h, w, blob, seed, tint) in TEXTURES.items():
        cv2.imwrite(str(OUT / f"{name}.png"), pattern(h, w, blob, seed, tint))
    print("wrote", ", ".join(f"{n}.png" for n in TEXTURES))
