"""Manifold least squares on optimistix (filled in by the foundation issue)."""
