"""The experiments of the paper's section 3 and the "beyond the paper" options, one module each.

``registry`` lists them (name, title, options, function); ``driver.run`` runs one and writes
``results.json``, ``report.md`` and its plots. Each experiment module has ``run(ds, settings, out)``
that trains what it needs per fold (``lab.Lab``) and returns a ``settings.Outcome``; ``tables`` holds
the result blocks and report tables they share. This package's ``__init__`` imports nothing, so
the command line can read the registry without loading torch or matplotlib.
"""
