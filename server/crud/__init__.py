"""What the routes call: each function takes a SQLAlchemy session, does one protocol step,
writes its audit entry, and raises :mod:`server.crud.errors` for the caller to map to 4xx."""
