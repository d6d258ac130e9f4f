"""The study report: what the study found, its figures and the HTML pages."""
