"""Static assets of the browser console (served by the FastAPI app)."""
