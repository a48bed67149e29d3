"""Plant models other than the paper's one-body roll equation (numerics only: no pydantic,
yaml or matplotlib, so that the engine's workers can import them cheaply)."""
