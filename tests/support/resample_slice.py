"""Resamples a volume on the plane of a slice echo3d wrote (its MetaImage: origin, spacing,
direction), with SimpleITK's ResampleImageFilter (linear), and compares: prints one JSON
line with the pixels compared and the fraction within one grey level.

python3 resample_slice.py VOLUME SLICE"""

import json
import sys

import numpy as np
import SimpleITK as sitk


def main(volume_path, slice_path):
    volume = sitk.Cast(sitk.ReadImage(volume_path), sitk.sitkFloat32)
    ours = sitk.ReadImage(slice_path)
    resampler = sitk.ResampleImageFilter()
    resampler.SetReferenceImage(ours)
    resampler.SetInterpolator(sitk.sitkLinear)
    resampler.SetDefaultPixelValue(-1.0)
    resampler.SetOutputPixelType(sitk.sitkFloat32)
    theirs = sitk.GetArrayFromImage(resampler.Execute(volume)).astype(np.float64).ravel()
    mine = sitk.GetArrayFromImage(ours).astype(np.float64).ravel()
    inside = theirs >= 0.0
    close = np.abs(mine[inside] - theirs[inside]) <= 1.0
    print(json.dumps({
        "pixels": int(mine.size),
        "compared": int(inside.sum()),
        "within_one": float(close.mean()) if inside.any() else 0.0,
        "direction": list(ours.GetDirection()),
        "origin": list(ours.GetOrigin()),
        "spacing": list(ours.GetSpacing()),
    }))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
