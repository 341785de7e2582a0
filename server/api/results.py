"""Placeholder router: filled in by the dashboard engineer."""

from fastapi import APIRouter

router = APIRouter()
