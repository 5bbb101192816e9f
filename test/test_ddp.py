"""Data-parallel training: two CPU processes under torchrun (gloo, 127.0.0.1) stay in lockstep."""
import os
import pathlib
import signal
import socket
import subprocess
import sys

import pytest
import torch

from monet_ros.training.trainer import init_distributed, TrainingError

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Run by each rank. Ranks start from different random weights on purpose: DDP must broadcast
# rank 0's. Each rank saves the weights it actually ends with, and the indices it was fed.
WORKER = '''
import sys, torch, torch.distributed as dist
from monet_ros.model.network import build_model
from monet_ros.training.config import load_train_config
from monet_ros.training.data import SyntheticDataset
from monet_ros.training.trainer import init_distributed, Trainer

class Recording(SyntheticDataset):
    seen = []

    def __getitem__(self, index):
        self.seen.append(int(index))
        return super().__getitem__(index)

rank, world = init_distributed()
out = sys.argv[1]
cfg = load_train_config(None, ['model.image_size=64', 'model.cnn_channels=8',
                               'model.planning_token_dim=8', 'model.attn_dim=8',
                               'model.control_pre_hidden=[32, 32]', 'quiet=true', 'threads=1',
                               'batch_size=8', 'max_steps=4', 'eval_every=2',
                               'checkpoint_every=4', 'data.augment.enabled=false'])
torch.manual_seed(100 + rank)
model = build_model(cfg.model)
init = {k: v.detach().clone() for k, v in model.state_dict().items()}
train = Recording(32, seed=0, image_size=64)
trainer = Trainer(cfg, model=model, train_set=train, val_set=SyntheticDataset(6, seed=1,
                  image_size=64), out_dir=out)
row = trainer.fit()
torch.save({'state': trainer.model.state_dict(), 'init': init, 'seen': train.seen,
            'world': world, 'rank_batch': trainer.rank_batch, 'val_l1': row['val_l1']},
           f'{out}/rank{rank}.pt')
dist.destroy_process_group()
'''


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_ranks_end_with_identical_weights(tmp_path):
    """Both ranks train on disjoint halves of each batch and end with the same weights."""
    script = tmp_path / 'worker.py'
    script.write_text(WORKER)
    out = tmp_path / 'run'
    env = {**os.environ, 'OMP_NUM_THREADS': '1', 'GLOO_SOCKET_IFNAME': 'lo',
           'PYTHONPATH': str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', '')}
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--nnodes', '1',
           '--nproc_per_node', '2', '--master_addr', '127.0.0.1',
           '--master_port', str(_free_port()), str(script), str(out)]
    # Own session: on a hang or failure the whole group (launcher + workers) is killed.
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None or proc.returncode != 0:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
    assert proc.returncode == 0, log[-4000:]

    ranks = [torch.load(out / f'rank{r}.pt', weights_only=True) for r in (0, 1)]
    assert all(r['world'] == 2 and r['rank_batch'] == 4 for r in ranks)
    a, b = ranks[0]['state'], ranks[1]['state']
    assert any(not torch.equal(ranks[0]['init'][k], ranks[1]['init'][k]) for k in a)
    for name in a:  # parameters and buffers (BN running stats) alike
        assert torch.equal(a[name], b[name]), name
    assert any(not torch.equal(ranks[0]['init'][k], a[k]) for k in a)  # it trained
    assert ranks[0]['val_l1'] == ranks[1]['val_l1']  # validation was all-reduced
    # DistributedSampler: 4 steps x 4 samples per rank, the two ranks' samples disjoint per
    # epoch (validation reads its own data set, so only training indices are recorded).
    seen0, seen1 = ranks[0]['seen'], ranks[1]['seen']
    assert len(seen0) == len(seen1) == 16
    assert not set(seen0) & set(seen1)
    # Rank 0 alone wrote the run directory.
    assert (out / 'checkpoints' / 'last.pt').is_file() and (out / 'metrics.csv').is_file()
    written = sorted(p.name for p in out.iterdir())
    assert written == ['checkpoints', 'config.yaml', 'metrics.csv', 'rank0.pt', 'rank1.pt']


def test_distributed_refuses_non_loopback_master(monkeypatch):
    """Only 127.0.0.1 / localhost may host the process group (nothing leaves this machine)."""
    monkeypatch.setenv('WORLD_SIZE', '2')
    monkeypatch.setenv('MASTER_ADDR', '10.1.2.3')
    with pytest.raises(TrainingError, match="MASTER_ADDR='10.1.2.3': .*loopback-only"):
        init_distributed()
    monkeypatch.setenv('WORLD_SIZE', '1')
    assert init_distributed() == (0, 1)
