"""Batches on any executor give the same results: this process, worker processes, Dask."""

import json

import cv2
import numpy as np
import pytest

from calharp.cli import main
from calharp.parallel import SerialExecutor, executor
from calharp.pipeline import MeasureParams
from calharp.synth import HarpScene, Look, Strings, render


@pytest.fixture(scope="module")
def small_photos(tmp_path_factory):
    d = tmp_path_factory.mktemp("par")
    paths = []
    for i in range(3):
        p = d / f"s{i}.png"
        scene = HarpScene(320, 240, Strings(n_strings=3), look=Look(noise=0.5, seed=i + 11))
        cv2.imwrite(str(p), render(scene.with_corner_shift(-4)).image)
        paths.append(p)
    (d / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return d, paths + [d / "bad.png"]


def test_serial_executor_is_an_executor():
    from concurrent.futures import Executor

    ex = SerialExecutor()
    assert isinstance(ex, Executor)
    assert ex.submit(sum, [1, 2]).result() == 3
    with pytest.raises(ZeroDivisionError):
        ex.submit(lambda: 1 / 0).result()


def test_jobs_2_gives_the_jobs_1_json(small_photos, tmp_path):
    _d, paths = small_photos
    outs = []
    for jobs in (1, 2):
        j = tmp_path / f"j{jobs}.json"
        assert main(["measure", *map(str, paths), "--json", str(j), "-q", "--jobs",
                     str(jobs)]) == 1  # the broken file fails, the others are measured
        outs.append(json.loads(j.read_text()))
    assert outs[0] == outs[1]
    assert [im["error"] is None for im in outs[0]["images"]] == [True, True, True, False]


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_results(small_photos):
    distributed = pytest.importorskip("distributed")
    from calharp import measure

    _d, paths = small_photos
    paths = [str(p) for p in paths[:2]]
    here = measure(paths, MeasureParams()).to_dict()
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        with executor(scheduler=cluster.scheduler_address) as ex:
            there = measure(paths, MeasureParams(), executor=ex).to_dict()
    assert json.dumps(here, sort_keys=True) == json.dumps(there, sort_keys=True)


def test_scheduler_without_distributed_is_a_usage_error(monkeypatch, small_photos, capsys):
    import builtins

    real = builtins.__import__

    def no_distributed(name, *a, **k):
        if name.startswith("distributed"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_distributed)
    _d, paths = small_photos
    assert main(["measure", str(paths[0]), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "calharp[dask]" in capsys.readouterr().err


def test_progress_callback_sees_every_photo(small_photos):
    from calharp import measure

    _d, paths = small_photos
    seen = []
    res = measure([str(p) for p in paths], progress=seen.append)
    assert sorted(r.path for r in seen) == sorted(r.path for r in res.images)
    assert np.isfinite(res.summary.rms_px)
