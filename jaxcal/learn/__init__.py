"""jaxcal.learn (see DESIGN.md)."""

__all__: list[str] = []
