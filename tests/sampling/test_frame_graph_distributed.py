"""Two gloo processes build the same training set, each computing its share of the frame graphs."""

import shutil

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from sampling_helpers import sequence_folder, write_db

from autoloop.sampling import SamplingConfig, TrainingSet
from autoloop.sampling.frame_graph import CACHE_NAME


def _rank(rank, world, root, db, port, out):
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8), rank=rank, world_size=world)
        clip = ts.sample(torch.Generator().manual_seed(rank))
        torch.save({"fingerprint": ts.fingerprint(), "frames": clip.frame_ids,
                    "graphs": [torch.from_numpy(s.graph.distances) for s in ts.sequences]}, out / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_two_ranks_share_the_graph_work(scenes, tmp_path):
    root = tmp_path / "data"
    for name in ("room", "street"):
        shutil.copytree(sequence_folder(scenes, name), root / name)
    db = write_db(tmp_path / "loops.db", root, {"room": [(3, 33)], "street": [(5, 35)]})
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_rank, args=(2, root, db, port, tmp_path), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{k}.pt", weights_only=True) for k in (0, 1))
    assert (root / "room" / CACHE_NAME).is_file() and (root / "street" / CACHE_NAME).is_file()
    assert r0["fingerprint"] == r1["fingerprint"]
    assert all(torch.equal(a, b) for a, b in zip(r0["graphs"], r1["graphs"]))
    single = TrainingSet.build([root], db, SamplingConfig(num_frames=8))
    assert single.fingerprint() == r0["fingerprint"]
    assert single.sample(torch.Generator().manual_seed(1)).frame_ids == r1["frames"]
