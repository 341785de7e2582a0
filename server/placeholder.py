"""A placeholder page until the live server lands."""

from fastapi import FastAPI
from fastapi.responses import HTMLResponse

app = FastAPI(title="socnav-assist")


@app.get("/", response_class=HTMLResponse)
def index() -> str:
    return "<h1>socnav-assist</h1><p>The live server is being built.</p>"
