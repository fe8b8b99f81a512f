"""Campaigns: configurations x drop heights x repeats, every drop kept in a SQLite index,
resumable, reported with statistics (bench-campaign; see bench/cli_campaign.py).

    from bench.campaign import load_campaign, Runner, build_report
    c = load_campaign("heights.yaml")
    Runner(c, "campaigns/heights", workers=2).run()
    rep = build_report("campaigns/heights")      # {"cells": [...], "comparisons": [...]}
"""
from .file import Campaign, CampaignError, load_campaign
from .report import build as build_report
from .runner import Runner, plan

__all__ = ["Campaign", "CampaignError", "Runner", "build_report", "load_campaign", "plan"]
