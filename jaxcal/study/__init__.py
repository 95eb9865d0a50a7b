"""jaxcal.study (see DESIGN.md)."""

__all__: list[str] = []
