"""The module a worker process of ``sdm serve`` starts from.

multiprocessing's spawn begins a worker by importing its parent's ``__main__``; the ``sdm``
command line imports every command's modules, seconds of work during which uvicorn's health
check can kill the worker. :func:`app.server.serve` makes this module the ``__main__`` that
workers import: it imports nothing, so a worker answers the health check at once and then
imports the app.
"""
