"""Where an experiment's tasks run: in this process, in N local processes, or on a Dask cluster.

An executor does three things (:class:`base.Executor`): ``submit`` a task (a picklable function and
its arguments, under a unique key), ``results`` yields every submitted task's result as it completes
(with its error instead once its retries are used up), and ``cancel`` stops what is still queued or
running. :func:`registry.make` builds one from ``--executor SPEC`` by its URL scheme, so another
engine (Ray: ``ray://HOST:PORT``) is one module and one registry entry.
"""
