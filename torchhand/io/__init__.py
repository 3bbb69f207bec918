"""Data in and out: input discovery and loading, fit configs, result files.

Modules:
    ``inputs``   videos, PNG-mask folders, ``.npz`` files and data-set folders → sequences;
    ``config``   the fit config (YAML, validated, with dotted overrides);
    ``results``  per-sequence result files and the data set's ``summary.json``.
"""
