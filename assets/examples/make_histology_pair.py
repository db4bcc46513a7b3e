"""Makes the histology example pair from one immunohistochemistry section.

The section is scikit-image's ``ihc.png``: colonic glands, the FHL2 protein revealed with DAB
(brown), a haematoxylin counterstain (blue); acquired at the Center for Microscopy And
Molecular Imaging (CMMI), no known copyright restrictions. Colour deconvolution (Ruifrok and
Johnston 2001, ``skimage.color.rgb2hed``) splits it into its two stains, each rendered alone:
- image 1 (fixed): the DAB stain, the protein's membranes and cytoplasm;
- image 0 (moving): the haematoxylin stain, the nuclei, moved by the known affine map
  ``H_0TO1`` (image 0 pixels -> image 1 pixels), the slide's white outside.

Landmarks: a grid over image 1, kept where both images hold tissue, in ANHIR CSV (``,X,Y``),
image 0's points through the inverse map.

    pip install scikit-image && python assets/examples/make_histology_pair.py
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from skimage import data, io
from skimage.color import hed2rgb, rgb2hed
from skimage.transform import AffineTransform, warp

HERE = Path(__file__).resolve().parent
# Rotation -17 degrees, scale 1.12, a slight shear, shifted: a section placed differently.
H_0TO1 = AffineTransform(scale=(1.12, 1.09), rotation=np.deg2rad(-17), shear=0.04).params
H_0TO1[:2, 2] = (-40.0, 95.0)
GRID = 8  # landmarks per side before the overlap test


def stain_alone(hed: np.ndarray, channel: int) -> np.ndarray:
    only = np.zeros_like(hed)
    only[..., channel] = hed[..., channel]
    return (np.clip(hed2rgb(only), 0, 1) * 255).round().astype(np.uint8)


def write_landmarks(path: Path, points: np.ndarray) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["", "X", "Y"])
        for index, (x, y) in enumerate(points):
            writer.writerow([index, f"{x:.2f}", f"{y:.2f}"])


def main() -> None:
    hed = rgb2hed(data.immunohistochemistry())
    haematoxylin, dab = stain_alone(hed, 0), stain_alone(hed, 2)
    height, width = dab.shape[:2]
    # image0(x0) = haematoxylin(H x0): warp samples its input at the map of each output pixel
    moving = warp(haematoxylin, AffineTransform(H_0TO1), output_shape=(height, width), cval=1.0)
    moving = (moving * 255).round().astype(np.uint8)
    io.imsave(HERE / "histology_h_moving.jpg", moving, quality=92)
    io.imsave(HERE / "histology_dab_fixed.jpg", dab, quality=92)

    margin = 24
    xs = np.linspace(margin, width - margin, GRID)
    ys = np.linspace(margin, height - margin, GRID)
    points1 = np.array([(x, y) for y in ys for x in xs])
    homogeneous = np.c_[points1, np.ones(len(points1))] @ np.linalg.inv(H_0TO1).T
    points0 = homogeneous[:, :2] / homogeneous[:, 2:]
    inside = np.all((points0 >= margin) & (points0 <= [width - margin, height - margin]), 1)
    write_landmarks(HERE / "histology_h_moving.csv", points0[inside])
    write_landmarks(HERE / "histology_dab_fixed.csv", points1[inside])
    print(f"{inside.sum()} landmarks; H_0to1 =\n{np.array2string(H_0TO1, precision=4)}")


if __name__ == "__main__":
    main()
