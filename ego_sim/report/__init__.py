"""Campaign reports: CSV tables (confusion matrices, bands, crashes, density sweep) and report.html."""
