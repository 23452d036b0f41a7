"""benchmarks/expert_dims.py reads back a cell only when it is exactly the evaluation asked for."""
import importlib.util
import json
from pathlib import Path

from germ_policy import evaluate as ev

_PATH = Path(__file__).resolve().parents[3] / "benchmarks" / "expert_dims.py"
_spec = importlib.util.spec_from_file_location("expert_dims", _PATH)
expert_dims = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(expert_dims)


def _write(cfg: ev.EvalConfig, **meta):
    cfg.out.mkdir(parents=True, exist_ok=True)
    results = [{"family": j.family, "seed": j.seed, "gait": j.gait, "success": j.seed % 2 == 0} for j in ev.plan(cfg)]
    rep = {**ev.report_meta(cfg), "results": results}
    (cfg.out / "results.json").write_text(json.dumps({**rep, **meta}))
    return results


def test_a_cell_is_read_back_only_if_checkpoint_field_mode_and_episodes_match(tmp_path):
    def cfg(**kw):
        base = dict(driver="policy", checkpoint="ck", families=("stop",), episodes=3, seed=10,
                    gaits=("trotting", "bounding"), out=tmp_path / "cell", expert_dims=("vy",))
        return ev.EvalConfig(**{**base, **kw})
    assert expert_dims.done_before(cfg()) is None                      # nothing there yet
    written = _write(cfg())
    assert expert_dims.done_before(cfg()) == written
    for other in (cfg(checkpoint="other"), cfg(expert_dims=("vx",)), cfg(expert_replace=True), cfg(episodes=4),
                  cfg(seed=11), cfg(gaits=("bounding",))):
        assert expert_dims.done_before(other) is None
    (tmp_path / "cell" / "results.json").unlink()
    _write(cfg(), latency_ms=50.0)                                      # a run under other options
    assert expert_dims.done_before(cfg()) is None
