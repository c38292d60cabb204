"""Files read back into the library's own objects, for Python users: the store's reader, then the
core type's constructor (the command line does the same inside each command). The core never reads a
file and the store never builds a core object; this module joins the two."""

from __future__ import annotations


def read_search_object(path, flights=None, validate_on=None):
    """The search of a search table file, the same object `search` returns (select reruns on it).

    Parameters
    ----------
    path : str or path-like
        A search table from `payloadctl search` (or `store.search.write_search`).
    flights : list of Flight, optional
        The flights it scored, in its order: needed to refit, for the ensemble pick and for
        radii left uncomputed; `select("best")` and `select("elbow")` need none.
    validate_on : Flight, optional
        Its cross-flight validation flight, if it had one.

    Returns
    -------
    models.search.Search
    """
    from .models.search.result import Search, SearchResult
    from .store.search import read_search

    return Search(SearchResult.from_table(*read_search(path)), list(flights or []), validate_on)
