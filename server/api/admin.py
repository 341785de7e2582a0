"""Placeholder router: filled in by the study engineer."""

from fastapi import APIRouter

router = APIRouter()
