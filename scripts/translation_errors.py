"""Translation and size errors of a NOCS evaluation's results folder: for each predicted object,
the distance to the nearest ground-truth object of its class (cm) and the mean difference of the
sorted box extents (cm), summarised as the median, the 90th percentile and the share under 2 cm.
Needs the Python package (`pip install ./crates/dualpose-py`).

    python3 scripts/translation_errors.py runs/vinet-compare/vinet-seed0/eval/test/vinet/results
"""

import argparse
import glob
import os

import numpy as np

import dualpose


def errors(folder):
    translation, size = [], []
    for path in sorted(glob.glob(os.path.join(folder, "*.pkl"))):
        r = dualpose.read_pickle(path)
        gt_ids, pred_ids = np.asarray(r["gt_class_ids"]), np.asarray(r["pred_class_ids"])
        gt, pred = np.asarray(r["gt_RTs"]), np.asarray(r["pred_RTs"])
        gt_scales, pred_scales = np.asarray(r["gt_scales"]), np.asarray(r["pred_scales"])
        for j, c in enumerate(pred_ids):
            same = np.where(gt_ids == c)[0]
            unposed = np.allclose(pred[j][:3, :3], np.eye(3)) and np.allclose(pred[j][:3, 3], 0)
            if len(same) == 0 or unposed:
                continue
            d = [np.linalg.norm(pred[j][:3, 3] - gt[k][:3, 3]) for k in same]
            k = same[int(np.argmin(d))]
            translation.append(100 * min(d))
            predicted = np.linalg.norm(pred[j][:3, :3], axis=0)[0] * pred_scales[j]
            truth = np.cbrt(np.linalg.det(gt[k][:3, :3])) * gt_scales[k]
            size.append(100 * np.abs(np.sort(predicted) - np.sort(truth)).mean())
    return np.array(translation), np.array(size)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    for folder in args.folders:
        t, s = errors(folder)
        if len(t) == 0:
            print(f"{folder}: no posed object")
            continue
        print(
            f"{folder}: {len(t)} objects; translation median {np.median(t):.2f} cm, "
            f"p90 {np.percentile(t, 90):.2f} cm, under 2 cm {100 * (t < 2).mean():.1f} %; "
            f"size median {np.median(s):.2f} cm"
        )


if __name__ == "__main__":
    main()
