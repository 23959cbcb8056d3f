"""Command lines (``jaxsinter simulate|plot|pack|sweep|sweep-plot|tomo``)."""
