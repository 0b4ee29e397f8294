"""Seed-aggregated comparisons of runs: `GET /api/compare`."""

from fastapi import APIRouter

router = APIRouter()
