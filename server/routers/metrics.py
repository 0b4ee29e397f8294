"""Metric ingest and series reads: `/api/runs/{id}/metrics`."""

from fastapi import APIRouter

router = APIRouter()
