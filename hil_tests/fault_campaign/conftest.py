"""Fixtures of the fault campaign: the session runs are made once per pytest session and shared by the
scenario tests (one shared session per stimulator for the faults a session survives, one session each for
those that end it); their results are written as JSON at the end (`ALFS_CAMPAIGN_RESULTS`, default
out/fault_campaign/results-<time>.json), which bench/fault_campaign_report.py aggregates.

``ALFS_CAMPAIGN_FULL=1``: the full matrix (every fault against every stimulator it applies to) instead of the
fast subset (scenarios.FAST_STIMULATOR). ``ALFS_CAMPAIGN_REPLAY=results.json``: no sessions, the assertions run
on the results stored by an earlier run (to read why a scenario failed, e.g. with --runxfail)."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

REPO = HERE.parents[1]


class CampaignRuns:
    def __init__(self, folder: Path):
        self.folder = folder
        self.shared: dict = {}
        self.terminal: dict = {}
        self.all: list = []
        self.replay = None
        if os.environ.get("ALFS_CAMPAIGN_REPLAY"):
            import json

            import campaign
            doc = json.loads(Path(os.environ["ALFS_CAMPAIGN_REPLAY"]).read_text())
            self.replay = {(r["stimulator"], r["name"]): campaign.ScenarioResult(**r) for r in doc["results"]}

    def result(self, scenario, stimulator):
        import campaign
        import scenarios as S

        if self.replay is not None:                     # ALFS_CAMPAIGN_REPLAY: the assertions on stored results
            key = (stimulator, scenario.name)
            if key not in self.replay:
                pytest.skip(f"not in the replayed results {os.environ.get('ALFS_CAMPAIGN_REPLAY')}")
            return self.replay[key]

        if scenario.terminal and scenario.name != "host_stop_key":
            key = (stimulator, scenario.name)
            if key not in self.terminal:
                res = campaign.run_terminal(stimulator, scenario, self.folder / stimulator / scenario.name)
                self.terminal[key] = res
                self.all.append(res)
            return self.terminal[key]
        if stimulator not in self.shared:
            folder = self.folder / stimulator / "shared_session"   # the session all shared scenarios run in
            res = campaign.run_session(stimulator, S.shared_plan(stimulator), folder)
            self.shared[stimulator] = {r.name: r for r in res}
            self.all.extend(res)
        return self.shared[stimulator][scenario.name]


@pytest.fixture(scope="session")
def campaign_runs(tmp_path_factory, product_elf):
    if not os.environ.get("LSLAPICFG"):
        os.environ["LSLAPICFG"] = str(REPO / "hil_tests" / "lsl_loopback.cfg")
    # the session children run in their scenario's folder: a relative path would not be found there and liblsl
    # would fall back to its network-wide default
    os.environ["LSLAPICFG"] = os.path.abspath(os.environ["LSLAPICFG"])
    runs = CampaignRuns(tmp_path_factory.mktemp("fault_campaign"))
    yield runs
    if runs.all:
        import campaign
        path = os.environ.get("ALFS_CAMPAIGN_RESULTS") or str(
            REPO / "out" / "fault_campaign" / f"results-{time.strftime('%Y%m%d-%H%M%S')}.json")
        campaign.results_json(runs.all, Path(path))
