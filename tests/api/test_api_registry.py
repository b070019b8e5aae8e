"""Registry write routes: the token check, uploads (tar, multipart), refusal of corrupt uploads, activate, rollback."""

from __future__ import annotations

import io
import tarfile

import numpy as np
import pytest
from api_testlib import TOKEN, bundle_tar
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.bundles.registry import Registry

URL = "/v1/robots/iiwa7/wrench"
Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]
AUTH = {"Authorization": f"Bearer {TOKEN}"}

WRITES = [
    ("put", "/v1/robots/iiwa7/models/new-1"),
    ("post", "/v1/robots/iiwa7/models/dls-1/activate"),
    ("post", "/v1/robots/iiwa7/rollback"),
    ("post", "/v1/registry/reload"),
]


@pytest.mark.parametrize(("method", "path"), WRITES)
def test_writes_need_the_token(client, method, path):
    r = getattr(client, method)(path)
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert r.json() == {"error": "registry_token_missing", "detail": (
        "this registry write needs the registry token (HTTP: Authorization: Bearer <token>)")}
    r = getattr(client, method)(path, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 403
    assert r.json()["error"] == "registry_token_invalid"
    assert client.get("/v1/robots/iiwa7/models").json()["versions"][1]["active"] is True  # nothing changed


def test_writes_disabled_without_a_server_token(settings, registry_dir):
    settings = settings.model_copy(update={"token": None})
    with TestClient(create_app(settings, Registry(registry_dir, None))) as c:
        r = c.post("/v1/robots/iiwa7/models/dls-1/activate", headers=AUTH)
    assert r.status_code == 403
    assert r.json()["error"] == "registry_writes_disabled"


def test_upload_activate_rollback(client, tmp_path):
    data = bundle_tar(tmp_path / "staging", "iiwa7", "dls-7", 0.5)
    r = client.put("/v1/robots/iiwa7/models/dls-7", content=data,
                   headers={**AUTH, "content-type": "application/x-tar"})
    assert r.status_code == 201, r.text
    assert r.json() == {"robot": "iiwa7", "version": "dls-7", "active": "pfem-1"}
    versions = {v["version"]: v for v in client.get("/v1/robots/iiwa7/models").json()["versions"]}
    assert versions["dls-7"]["valid"] is True and versions["dls-7"]["kind"] == "jacobian"
    # A nearly stretched arm: near-singular, the one kind of pose where the DLS model damps (elsewhere it is exact).
    q_near_singular = [0.0, 1e-3, 0.0, 1e-3, 0.0, 1e-3, 0.0]
    body = {"q": q_near_singular, "tau": TAU}
    pfem = client.post(URL, json=body).json()
    assert "near_singular" in pfem["flags"]
    assert client.post("/v1/robots/iiwa7/models/dls-7/activate", headers=AUTH).json()["active"] == "dls-7"
    dls = client.post(URL, json=body).json()
    assert dls["version"] == "dls-7" and not np.allclose(dls["wrench"], pfem["wrench"])
    r = client.post("/v1/robots/iiwa7/rollback", headers=AUTH)
    assert r.status_code == 200 and r.json()["active"] == "pfem-1"
    assert client.post(URL, json=body).json()["wrench"] == pfem["wrench"]


def test_multipart_upload(client, tmp_path):
    data = bundle_tar(tmp_path / "staging", "iiwa7", "dls-8", 0.2)
    r = client.put("/v1/robots/iiwa7/models/dls-8", files={"bundle": ("dls-8.tar", data, "application/x-tar")},
                   headers=AUTH)
    assert r.status_code == 201, r.text


def test_multipart_parts_reach_the_registry_as_files_not_bytes(client, registry, tmp_path, monkeypatch):
    """A multipart upload is parsed as it arrives; each part is a (spooled) file handed on as a file object."""
    data = bundle_tar(tmp_path / "staging", "iiwa7", "dls-9", 0.2)
    seen = []
    real = registry.upload

    def upload(robot, version, payload, token, activate=False):
        seen.append(payload)
        return real(robot, version, payload, token, activate)

    monkeypatch.setattr(registry, "upload", upload)
    r = client.put("/v1/robots/iiwa7/models/dls-9", files={"bundle": ("dls-9.tar", data, "application/x-tar")},
                   headers=AUTH)
    assert r.status_code == 201, r.text
    assert hasattr(seen[0], "read") and not isinstance(seen[0], bytes | bytearray)
    # the 'files' form: one file part per bundle file, named by its path in the bundle
    with tarfile.open(fileobj=io.BytesIO(bundle_tar(tmp_path / "staging2", "iiwa7", "dls-10", 0.2))) as tar:
        members = [m for m in tar.getmembers() if m.isfile()]
        root = members[0].name.split("/")[0]
        parts = [("files", (m.name.removeprefix(root + "/"), tar.extractfile(m).read())) for m in members]
    r = client.put("/v1/robots/iiwa7/models/dls-10", files=parts, headers=AUTH)
    assert r.status_code == 201, r.text
    assert isinstance(seen[1], dict) and all(hasattr(f, "read") for f in seen[1].values())
    versions = [v["version"] for v in client.get("/v1/robots/iiwa7/models").json()["versions"]]
    assert {"dls-9", "dls-10"} <= set(versions)


def test_multipart_limit_and_malformed_forms(settings, registry):
    settings = settings.model_copy(update={"max_upload_bytes": 2000})
    with TestClient(create_app(settings, registry)) as c:
        r = c.put("/v1/robots/iiwa7/models/big-2", files={"bundle": ("b.tar", b"x" * 5000)}, headers=AUTH)
        assert r.status_code == 413 and r.json()["error"] == "body_too_large"
        r = c.put("/v1/robots/iiwa7/models/bad-2", content=b"--nope\r\nno headers", headers={
            **AUTH, "content-type": "multipart/form-data"})  # no boundary
        assert r.status_code == 422 and r.json()["error"] == "invalid_field"
        assert r.json()["detail"].startswith("body: not a readable multipart form")
        r = c.put("/v1/robots/iiwa7/models/bad-3", files={"other": ("x.bin", b"abc")}, headers=AUTH)
        assert r.status_code == 422 and "needs a file field 'bundle'" in r.json()["detail"]
        r = c.put("/v1/robots/iiwa7/models/bad-4", files={"bundle": ("x.tar", b"")}, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"] == "body: empty upload: send the bundle as a tar"


def test_corrupt_upload_is_refused_and_the_active_version_keeps_serving(client, tmp_path):
    good = bundle_tar(tmp_path / "staging", "iiwa7", "bad-1", 0.1)
    # Tamper with the manifest's damping after hashing: the bundle no longer verifies.
    src = tarfile.open(fileobj=io.BytesIO(good))
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w") as dst:
        for m in src.getmembers():
            f = src.extractfile(m)
            content = f.read() if f else None
            if m.name.endswith("manifest.json"):
                content = content.replace(b'"provenance"', b'"extra_field": 1, "provenance"')
                m.size = len(content)
            dst.addfile(m, io.BytesIO(content) if content is not None else None)
    r = client.put("/v1/robots/iiwa7/models/bad-1", content=out.getvalue(), headers=AUTH)
    assert r.status_code == 422
    assert r.json()["error"] == "upload_refused" and "the active version keeps serving" in r.json()["detail"]
    r = client.put("/v1/robots/iiwa7/models/junk-1", content=b"not a tar at all", headers=AUTH)
    assert r.status_code == 422 and r.json()["error"] == "upload_refused"
    assert "bad-1" not in [v["version"] for v in client.get("/v1/robots/iiwa7/models").json()["versions"]]
    assert client.post(URL, json={"q": Q, "tau": TAU}).json()["version"] == "pfem-1"


def test_duplicate_version_and_empty_upload(client):
    r = client.put("/v1/robots/iiwa7/models/pfem-1", content=b"x", headers=AUTH)
    assert r.status_code == 409 and r.json()["error"] == "upload_refused"
    r = client.put("/v1/robots/iiwa7/models/pfem-9", content=b"", headers=AUTH)
    assert r.status_code == 422 and r.json() == {"error": "invalid_field",
                                                 "detail": "body: empty upload: send the bundle as a tar"}


def test_upload_size_limit(settings, registry):
    settings = settings.model_copy(update={"max_upload_bytes": 100})
    with TestClient(create_app(settings, registry)) as c:
        r = c.put("/v1/robots/iiwa7/models/big-1", content=b"x" * 1000, headers=AUTH)
    assert r.status_code == 413 and r.json()["error"] == "body_too_large"


def test_activate_unknown_version(client):
    r = client.post("/v1/robots/iiwa7/models/nope-1/activate", headers=AUTH)
    assert r.status_code == 404 and r.json()["error"] == "bundle_not_found"


def test_reload_picks_up_a_version_written_on_disk(client, registry_dir):
    from api_testlib import make_bundle

    make_bundle(registry_dir, "iiwa7", "dls-5", 0.3)
    (registry_dir / "iiwa7" / "ACTIVE").write_text("dls-5\n")
    assert client.post(URL, json={"q": Q, "tau": TAU}).json()["version"] == "pfem-1"
    r = client.post("/v1/registry/reload", headers=AUTH)
    assert r.status_code == 200 and r.json()["robots"] == ["iiwa7", "ur5"]
    assert client.post(URL, json={"q": Q, "tau": TAU}).json()["version"] == "dls-5"
    assert 'wrench_bundle_reloads_total 1.0' in client.get("/metrics").text
