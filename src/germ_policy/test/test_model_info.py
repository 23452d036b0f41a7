import json

import pytest

from germ_policy import model_info
from germ_policy.policies.germ.configuration_germ import GermConfig, parse_overrides
from germ_policy.policies.germ.modeling_germ import GermModel


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_parse_overrides_reads_json_values_and_keeps_strings():
    assert parse_overrides(["d_model=256", "spatial_position=true", "backbone=efficientnet-lite0",
                            "history_ticks=[0,2]"]) == {
        "d_model": 256, "spatial_position": True, "backbone": "efficientnet-lite0", "history_ticks": [0, 2]}
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse_overrides(["d_model"])


def test_active_parameters_count_top_k_of_the_experts():
    cfg = GermConfig.from_preset("tiny", "germ", pretrained_backbone=False)
    model = GermModel(cfg)
    rows = model_info.count_parameters(model)
    # Every expert tensor of the MoE FFNs (not the routers) counts top_k / num_experts when active.
    experts = sum(p.numel() for n, p in model.named_parameters()
                  if ".ffn." in n and not n.endswith(("w_gate", "w_noise")))
    total = sum(r["total"] for r in rows)
    active = sum(r["active"] for r in rows)
    assert total == sum(p.numel() for p in model.parameters())
    assert total - active == experts * (cfg.num_experts - cfg.top_k) // cfg.num_experts


def test_set_changes_the_counted_models(capsys):
    assert model_info.main(["--preset", "tiny", "--model", "germ", "--model", "rt1", "--json"]) == 0
    base = _last_json(capsys)
    assert model_info.main(["--preset", "tiny", "--model", "germ", "--model", "rt1",
                            "--set", "d_model=256", "--set", "expert_hidden=256", "--json"]) == 0
    out = capsys.readouterr().out
    wide = json.loads(out.strip().splitlines()[-1])
    assert "germ / preset tiny, d_model=256, expert_hidden=256" in out
    assert "d=256" in out and "hidden 256" in out
    assert wide["germ_total_m"] > base["germ_total_m"] and wide["rt1_total_m"] > base["rt1_total_m"]


@pytest.mark.parametrize("item, message", [("d_model", "FIELD=VALUE"), ("width=3", "unknown config fields")])
def test_set_refuses_bad_items_with_a_clear_error(capsys, item, message):
    with pytest.raises(SystemExit) as exc:
        model_info.main(["--preset", "tiny", "--set", item])
    assert exc.value.code == 2 and message in capsys.readouterr().err
