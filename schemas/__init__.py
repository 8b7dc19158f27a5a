"""Pydantic models and contracts shared by every part of the pipeline.

Onboard code imports only the unit-free modules (``errors``, ``specs``, ``bundle``, ``packet``,
``update``, ``telemetry``); the mission model and its unit parsing need unyt and live in
``mission`` and ``quantity``. Import what you need from its module
(``from schemas.mission import MissionConfig``, ``from schemas.loader import load_mission``).
"""
