"""Infrastructure: worker process pools (``parallel``) and self-contained HTML reports."""
