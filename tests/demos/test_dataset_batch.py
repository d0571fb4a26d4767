"""The batched data path (`DemoDataset.__getitems__`, one gather per key) gives exactly the windows,
padding and random crops of the per-item path (`__getitem__` + default collate), in the same order."""

import numpy as np
import pytest
import torch

from mbabench import constants as C
from mbabench.demos.dataset import DemoDataset
from mbabench.demos.store import write_store
from mbabench.policies.encoders import ImageEncoder


def _store(tmp_path, lengths=(23, 17, 30, 19)):
    rng = np.random.default_rng(0)
    eps = []
    for n in lengths:
        q = rng.standard_normal((n, 4))
        eps.append({"point_cloud": rng.standard_normal((n, 16, 6)).astype(np.float32),
                    "img": rng.integers(0, 256, (n, 12, 12, 3), dtype=np.uint8),
                    "state": rng.standard_normal((n, 9)).astype(np.float32),
                    "action": rng.standard_normal((n, 4)).astype(np.float32),
                    "object_pose": np.concatenate([rng.standard_normal((n, 3)), q / np.linalg.norm(q, axis=1, keepdims=True)], 1).astype(np.float32)})
    return write_store(tmp_path / "s.zarr", eps, {"task": "toy"})


@pytest.mark.parametrize("keys,color,motion", [((C.POINT_CLOUD, C.AGENT_POS), False, True),
                                               ((C.POINT_CLOUD, C.AGENT_POS), True, False),
                                               ((C.IMAGE, C.AGENT_POS), False, True)])
def test_batch_equals_stacked_items(tmp_path, keys, color, motion):
    ds = DemoDataset(_store(tmp_path), obs_keys=keys, split="all", with_object_motion=motion, use_pc_color=color)
    idx = [0, 5, len(ds) - 1, 3, 3, 17]  # the first and last windows are padded; a repeated index
    batch = ds.__getitems__(idx)
    items = [ds[i] for i in idx]
    assert set(batch) == set(items[0])
    for k in batch:
        ref = torch.stack([it[k] for it in items])
        assert batch[k].dtype == ref.dtype and batch[k].shape == ref.shape, k
        assert torch.equal(batch[k], ref), k
        assert batch[k].is_contiguous(), k


def test_loader_gives_the_same_batches_in_the_same_order(tmp_path):
    ds = DemoDataset(_store(tmp_path), obs_keys=(C.POINT_CLOUD, C.AGENT_POS), split="train", with_object_motion=True)
    old = torch.utils.data.DataLoader(_PerItem(ds), batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(3))
    new = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(3),
                                      collate_fn=DemoDataset.collate)
    n = 0
    for a, b in zip(old, new, strict=True):
        for k in a:
            assert torch.equal(a[k], b[k]), k
        n += 1
    assert n == len(old) > 1


def test_split_views_share_one_converted_store(tmp_path):
    ds = DemoDataset(_store(tmp_path), split="train")
    val = ds.split_view("val")
    assert val._tensors() is ds._tensors()
    assert len(val) and torch.equal(val.__getitems__([0])[C.ACTION][0], val[0][C.ACTION])


def test_same_random_crop(tmp_path):
    ds = DemoDataset(_store(tmp_path), obs_keys=(C.IMAGE, C.AGENT_POS), split="all")
    idx = list(range(0, len(ds), 7))
    enc = ImageEncoder(9, image_size=12, crop_size=9).train()
    crops = []
    for img in (ds.__getitems__(idx)[C.IMAGE], torch.stack([ds[i][C.IMAGE] for i in idx])):
        torch.manual_seed(0)
        crops.append(enc.crop(img.flatten(0, 1)))
    assert torch.equal(*crops)


class _PerItem(torch.utils.data.Dataset):
    """The old path: `__getitem__` per window, then the default collate."""

    def __init__(self, ds):
        self.ds = ds

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        return self.ds[i]
