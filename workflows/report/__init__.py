"""Stage 5: the study report, one self-contained HTML page (``page``)."""
