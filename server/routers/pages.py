"""The dashboard's HTML pages and the plotly.js bundle they draw with."""

from fastapi import APIRouter

router = APIRouter()
