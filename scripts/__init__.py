"""The scripts that regenerate the results and the shipped models; run each from the repository
root as ``python -m scripts.NAME`` (e.g. ``python -m scripts.tracking --smoke``)."""
