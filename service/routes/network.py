from __future__ import annotations

from fastapi import APIRouter, Response

from service.deps import Admin, StoreDep
from service.errors import model_error
from service.schemas import ERRORS, NetworkPut
from solver_core.errors import ModelError
from solver_core.loaders.json_format import NetworkDoc

router = APIRouter(prefix="/v1/network", tags=["network"], responses={422: ERRORS[422]})


@router.get("", response_model=NetworkDoc, summary="The network the loop plans on")
def get_network(store: StoreDep, response: Response) -> NetworkDoc:
    """GET /v1/network: the uploaded network, its version in X-Network-Version."""
    version, _, doc = store.network()
    response.headers["X-Network-Version"] = str(version)
    return NetworkDoc.model_validate(doc)


@router.put("", response_model=NetworkPut, dependencies=[Admin], responses={409: ERRORS[409], 413: ERRORS[413]},
            summary="Upload a network (validated; chargers in service reset to installed)")
def put_network(doc: NetworkDoc, store: StoreDep) -> NetworkPut:
    """PUT /v1/network: validate and store a new network version."""
    try:
        doc.to_network()
    except ModelError as exc:
        raise model_error(exc, "network") from exc
    return NetworkPut(version=store.put_network(doc))
