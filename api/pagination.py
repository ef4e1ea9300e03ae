"""Pagination of the list endpoints (``GET /recordings``, ``GET /jobs``): ``?limit=&offset=`` parameters and the
response headers ``X-Total-Count`` and ``Link: <...>; rel="next"`` (RFC 8288)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Query, Request, Response

DEFAULT_LIMIT = 50
MAX_LIMIT = 500
MAX_OFFSET = 1_000_000_000
"""Largest ``offset`` (beyond every list a key can have; bounded so that no database sees an integer it cannot
hold: ``2**63`` would overflow SQLite's and PostgreSQL's 64-bit OFFSET)."""


@dataclass(frozen=True)
class Page:
    """One page of a list: ``limit`` rows after skipping ``offset``."""

    limit: int
    offset: int

    def headers(self, response: Response, request: Request, *, total: int) -> None:
        """``X-Total-Count`` and, while more rows follow, ``Link`` to the next page."""
        response.headers["X-Total-Count"] = str(total)
        if self.offset + self.limit < total:
            url = request.url.include_query_params(limit=self.limit, offset=self.offset + self.limit)
            response.headers["Link"] = f'<{url}>; rel="next"'


def page(
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT, description="page size")] = DEFAULT_LIMIT,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET, description="rows to skip")] = 0,
) -> Page:
    return Page(limit=limit, offset=offset)


PageDep = Annotated[Page, Depends(page)]
