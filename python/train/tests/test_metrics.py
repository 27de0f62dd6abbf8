import numpy as np
import pytest

from pourit_train.camproc import Confusion, cls_metrics, iou, normalize_cam, upsample_bilinear


def test_confusion_hand_made():
    gt = np.zeros((4, 4), np.uint8)
    gt[0, :2] = 1  # 2 fg pixels
    pred = np.zeros((4, 4), np.uint8)
    pred[0, 1:3] = 1  # 1 tp, 1 fp, 1 fn
    c = Confusion()
    c.add(gt, pred)
    m = c.metrics()
    assert m["confusion"] == [[13, 1], [1, 1]]
    assert m["iou_fg"] == pytest.approx(1 / 3)
    assert m["iou_bg"] == pytest.approx(13 / 15)
    assert m["miou"] == pytest.approx((1 / 3 + 13 / 15) / 2)
    assert m["pixel_acc"] == pytest.approx(14 / 16)
    assert m["mean_acc"] == pytest.approx((13 / 14 + 1 / 2) / 2)
    # accumulation over images
    c.add(gt, gt)
    assert c.metrics()["confusion"] == [[27, 1], [1, 3]]


def test_all_background_baseline():
    gt = np.zeros((10, 10))
    gt[2:4, 2:4] = 1
    c = Confusion()
    c.add(gt, np.zeros_like(gt))
    m = c.metrics()
    assert m["iou_fg"] == 0 and m["iou_bg"] == pytest.approx(0.96) and m["miou"] == pytest.approx(0.48)


def test_cls_metrics_and_iou():
    r = cls_metrics([1, 1, 0, 0, 1], [1, 0, 1, 0, 1])
    assert r["precision"] == pytest.approx(2 / 3) and r["recall"] == pytest.approx(2 / 3) and r["f1"] == pytest.approx(2 / 3)
    assert cls_metrics([0, 0], [0, 0])["f1"] == 0.0
    assert iou(np.eye(3), np.eye(3)) == 1.0 and iou(np.eye(3), np.zeros((3, 3))) == 0.0


def test_upsample_matches_torch():
    torch = pytest.importorskip("torch")
    import torch.nn.functional as F

    a = np.random.default_rng(0).normal(size=(5, 7)).astype(np.float32)
    ref = F.interpolate(torch.tensor(a)[None, None], size=(80, 112), mode="bilinear", align_corners=False)[0, 0].numpy()
    assert np.abs(upsample_bilinear(a, 80, 112) - ref).max() < 1e-5


def test_normalize_cam_decision():
    raw = np.array([[-1.0, 2.0], [0.5, 1.0]], np.float32)
    c = normalize_cam(raw, 4, 4, logit=1.0)
    assert c.min() == 0 and c.max() == pytest.approx(1.0, abs=1e-4)
    assert not normalize_cam(raw, 4, 4, logit=-0.1).any()
