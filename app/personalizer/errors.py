"""Errors of the Personalizer routes in Personalizer's own form (its ``ErrorResponse``)::

    {"error": {"code": "InvalidRankRequest", "message": "...", "target": "actions"}}

with the code in the ``x-ms-error-code`` header too. Bad input is 400 there (sdm's own routes say
422); the code is the route's ``Invalid...Request`` unless the error names a finer one.
"""

from __future__ import annotations

from fastapi.responses import JSONResponse

PREFIX = "/personalizer/"
#: The code of bad input on each kind of route, from the reference's PersonalizerErrorCode.
INVALID_BY_ROUTE = (
    ("/rank", "InvalidRankRequest"),
    ("/reward", "InvalidRewardRequest"),
    ("/activate", "InvalidEventIdToActivate"),
    ("/configurations/service", "InvalidServiceConfiguration"),
    ("/configurations/policy", "InvalidPolicyConfiguration"),
)
CODE_BY_STATUS = {
    401: "PermissionDenied",
    403: "PermissionDenied",
    404: "ResourceNotFound",
    413: "PayloadSizeExceeded",
}


def is_personalizer(path: str) -> bool:
    return path.startswith(PREFIX)


def error_code(status: int, path: str, target: str | None) -> str:
    if status in (400, 422) and target != "api-version":
        return next((code for end, code in INVALID_BY_ROUTE if path.endswith(end)), "BadRequest")
    return CODE_BY_STATUS.get(status, "InternalServerError" if status >= 500 else "BadRequest")


def error_response(
    status: int,
    message: str,
    path: str,
    code: str | None = None,
    target: str | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    """The Personalizer error body for an error of ``status`` on the route ``path``."""
    code = code or error_code(status, path, target)
    error: dict[str, str] = {"code": code, "message": message}
    if target is not None:
        error["target"] = target
    return JSONResponse(
        {"error": error},
        status_code=400 if status == 422 else status,
        headers={**(headers or {}), "x-ms-error-code": code},
    )
