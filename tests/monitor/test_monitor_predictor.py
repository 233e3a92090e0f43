"""The stacked tick predictor: equal to the per-model form, batched == single, no sklearn at run time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from control_core.monitor.train import TrainResult


def _inputs(res: TrainResult, n: int, seed: int) -> np.ndarray:
    """Raw feature vectors drawn around the training envelope of each input."""
    art = res.artifact
    lo = {}
    for m in art.models:
        for k, name in enumerate(m.folded.inputs):
            lo[name] = (m.x_mean[k], m.x_scale[k])
    rng = np.random.default_rng(seed)
    names = art.features.input_names
    mu = np.array([lo[n_][0] for n_ in names])
    sd = np.array([lo[n_][1] for n_ in names])
    return mu + sd * rng.normal(size=(n, len(names))) * 1.2


def test_stacked_equals_per_model_form(rich_result: TrainResult) -> None:
    art = rich_result.artifact
    pred = art.predictor()
    assert pred.model_names == ("tension", "omega_u", "omega_r")
    X = _inputs(rich_result, 50, seed=1)
    for x in X:
        mean, var = pred.predict(x)
        for k, m in enumerate(art.models):
            cols = [pred.index[i] for i in m.folded.inputs]
            mu_k, var_k = m.folded.predict(x[cols])
            np.testing.assert_allclose(mean[k], mu_k, rtol=1e-10, atol=1e-10 * m.y_scale)
            np.testing.assert_allclose(var[k], var_k, rtol=0.0, atol=1e-9 * m.folded.s)


def test_batched_equals_single(rich_result: TrainResult) -> None:
    pred = rich_result.artifact.predictor()
    y_scale = np.array([m.y_scale for m in rich_result.artifact.models])
    prior = np.array([m.folded.s for m in rich_result.artifact.models])
    X = _inputs(rich_result, 17, seed=2)
    mean_b, var_b = pred.predict_batch(X)
    assert mean_b.shape == var_b.shape == (17, 3)
    for s in range(X.shape[0]):
        mean, var = pred.predict(X[s])  # same sums in another order: agree to rounding
        np.testing.assert_array_less(np.abs(mean_b[s] - mean), 1e-10 * y_scale)
        np.testing.assert_array_less(np.abs(var_b[s] - var), 1e-12 * prior)


def test_predict_reuses_its_buffers_and_variance_has_the_noise_floor(rich_result: TrainResult) -> None:
    pred = rich_result.artifact.predictor()
    x = _inputs(rich_result, 1, seed=3)[0]
    m1, v1 = pred.predict(x)
    m2, v2 = pred.predict(x + 1.0)
    assert m1 is m2 and v1 is v2  # the tick allocates no result arrays
    far = x + 1e6
    _, v_far = pred.predict(far)
    floors = np.array([m.folded.var_floor for m in rich_result.artifact.models])
    prior = np.array([m.folded.s for m in rich_result.artifact.models])
    np.testing.assert_allclose(v_far, prior, rtol=1e-12)  # far from data: the prior variance
    assert np.all(v1 >= floors)


def test_pack_lays_out_named_inputs(rich_result: TrainResult) -> None:
    pred = rich_result.artifact.predictor()
    values = {n: float(i) for i, n in enumerate(pred.input_names)}
    np.testing.assert_array_equal(pred.pack(values), np.arange(pred.n_inputs, dtype=float))


def test_runtime_path_does_not_import_sklearn(rich_result: TrainResult, tmp_path: Path) -> None:
    path = tmp_path / "monitor.npz"
    rich_result.artifact.save(path)
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from control_core.monitor.artifact import load\n"
        f"p = load({str(path)!r}).predictor()\n"
        "mean, var = p.predict(np.zeros(p.n_inputs))\n"
        "assert mean.shape == (3,) and var.shape == (3,)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'control_core.monitor.train'))\n"
        "print('IMPORTED', bad)\n"
        "import control_core.monitor.predictor\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert "IMPORTED []" in out.stdout, out.stdout + out.stderr
    code2 = ("import sys, control_core.monitor.predictor\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] in ('sklearn', 'scipy')))\n")
    out2 = subprocess.run([sys.executable, "-c", code2], capture_output=True, text=True, check=True,
                          cwd=Path(__file__).resolve().parents[2])
    assert out2.stdout.strip() == "[]"  # the predictor module needs numpy only
