"""The shipped Hydra SearchPathPlugin makes agent=pie_agent(_small) resolve in a NAVSIM-like app without shadowing
NAVSIM's own configs, and PIE_NAVSIM_HYDRA_SEARCHPATH=0 switches it off."""
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Composes like NAVSIM's entry points: a primary config whose hydra.searchpath names the "common" tree.
SCRIPT = textwrap.dedent("""
    import json, os, sys
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    primary = sys.argv[1]
    results = {}
    for name, agent, switch in [("pie", "pie_agent_small", "1"), ("cv", "constant_velocity_agent", "1"),
                                ("off", "pie_agent_small", "0")]:
        os.environ["PIE_NAVSIM_HYDRA_SEARCHPATH"] = switch
        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=primary, version_base=None):
                cfg = compose(config_name="default_training", overrides=[f"agent={agent}"])
            results[name] = {"target": cfg.agent.get("_target_"), "who": cfg.agent.get("who"),
                             "preset": cfg.agent.get("config", {}).get("preset")}
        except Exception as error:  # noqa: BLE001 - reported to the test
            results[name] = {"error": f"{type(error).__name__}: {error}"}
    print(json.dumps(results))
""")


def _navsim_like_tree(tmp_path: Path) -> Path:
    common = tmp_path / "common" / "agent"
    common.mkdir(parents=True)
    (common / "constant_velocity_agent.yaml").write_text("who: navsim's own file\n")
    primary = tmp_path / "training"
    primary.mkdir()
    (primary / "default_training.yaml").write_text(
        f"hydra:\n  searchpath:\n    - file://{tmp_path / 'common'}\n"
        "defaults:\n  - agent: constant_velocity_agent\n  - _self_\n")
    return primary


def test_plugin_adds_pie_agents_without_shadowing_navsim(tmp_path):
    primary = _navsim_like_tree(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(primary)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout.strip().splitlines()[-1])
    assert results["pie"] == {"target": "pie_agent.agent.PIEAgent", "who": None, "preset": "small"}
    assert results["cv"]["who"] == "navsim's own file"  # the app's own agent config still wins
    assert "error" in results["off"] and "pie_agent_small" in results["off"]["error"]


def test_pie_config_package_holds_only_pie_agents():
    """pkg://pie_agent.configs is safe on any search path only while it holds no name another tree uses."""
    files = sorted(str(p.relative_to(ROOT / "pie_agent" / "configs"))
                   for p in (ROOT / "pie_agent" / "configs").rglob("*.yaml"))
    assert files == ["agent/pie_agent.yaml", "agent/pie_agent_small.yaml"]
    ours = {p.name for p in (ROOT / "navsim_ext" / "configs" / "agent").glob("*.yaml")}
    assert not ours & {"pie_agent.yaml", "pie_agent_small.yaml"}
