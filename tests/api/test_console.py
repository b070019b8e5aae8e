"""The console's routes without a browser: files, registry view, access rules, uploads and their jobs."""

from __future__ import annotations

import time

import pytest
from api_testlib import TOKEN
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.api.console import UI_FILES

JOB_DEADLINE_S = 180.0  # a spawned worker imports numpy and Pinocchio; generous on a loaded 2-core machine


def _wait_job(client: TestClient, job_id: str) -> dict:
    deadline = time.monotonic() + JOB_DEADLINE_S
    while time.monotonic() < deadline:
        job = client.get(f"/ui/api/jobs/{job_id}").json()
        if job["state"] not in ("starting", "running"):
            return job
        time.sleep(0.2)  # polling interval, not a wait for an outcome
    raise AssertionError(f"job {job_id} still running after {JOB_DEADLINE_S} s: {job}")


def test_page_and_its_files_are_served(client: TestClient) -> None:
    r = client.get("/ui", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/ui/"
    page = client.get("/ui/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    for name, media in UI_FILES.items():
        if name == "index.html":
            continue
        assert f"/ui/static/{name}" in page.text  # every shipped file is used by the page
        f = client.get(f"/ui/static/{name}")
        assert f.status_code == 200 and f.headers["content-type"] == media and len(f.content) > 100
    # nothing but the listed files: no path into the package
    assert client.get("/ui/static/..%2Fconsole.py").status_code in (404, 422)
    assert client.get("/ui/static/console.py").status_code == 422


def test_registry_view_has_active_history_and_provenance(client: TestClient) -> None:
    d = client.get("/ui/api/registry/iiwa7").json()
    assert d["writable"] is True
    by_version = {v["version"]: v for v in d["versions"]}
    assert set(by_version) == {"pfem-1", "dls-1"}
    assert by_version["pfem-1"]["active"] and not by_version["dls-1"]["active"]
    r = client.post("/v1/robots/iiwa7/models/dls-1/activate", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200
    d = client.get("/ui/api/registry/iiwa7").json()
    assert [v["version"] for v in d["versions"] if v["active"]] == ["dls-1"]
    assert d["history"][0]["action"] == "activate" and d["history"][0]["version"] == "dls-1"
    assert client.get("/ui/api/registry/nosuchrobot").status_code == 404


def test_other_machines_need_the_token_over_tls(settings, registry) -> None:
    app = create_app(settings, registry)
    with TestClient(app, client=("10.1.2.3", 40000), raise_server_exceptions=False) as remote:
        assert remote.get("/ui/").status_code == 200  # the page itself holds no data
        r = remote.get("/ui/api/jobs")
        assert r.status_code == 401 and r.json()["error"] == "console_access_refused"
        assert remote.get("/ui/api/jobs", headers={"Authorization": "Bearer wrong"}).status_code == 401
        # the right token over plaintext from another machine: refused, the token would travel in the clear
        r = remote.get("/ui/api/jobs", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 403 and r.json()["error"] == "token_over_plaintext"
    with TestClient(app, base_url="https://testserver", client=("10.1.2.3", 40000)) as remote_tls:
        assert remote_tls.get("/ui/api/jobs", headers={"Authorization": f"Bearer {TOKEN}"}).json() == {"jobs": []}


def test_writes_from_another_site_are_refused(client: TestClient) -> None:
    r = client.post("/ui/api/twin", json={"robot": "iiwa7"}, headers={"Origin": "https://elsewhere.example"})
    assert r.status_code == 403 and r.json()["error"] == "console_origin_refused"
    r = client.post("/ui/api/diagnose?robot=iiwa7&name=a.csv", content=b"t\n0\n",
                    headers={"Origin": "https://elsewhere.example"})
    assert r.status_code == 403


@pytest.mark.parametrize(("query", "body", "status", "words"), [
    ("robot=iiwa7&name=rec.txt", b"x", 422, ".parquet or .csv"),
    ("robot=nosuch&name=rec.csv", b"x", 422, "robot: one of iiwa7, ur5"),
    ("robot=iiwa7&name=rec.csv", b"", 422, "empty"),
])
def test_bad_uploads_say_what_to_fix(client: TestClient, query: str, body: bytes, status: int, words: str) -> None:
    r = client.post(f"/ui/api/diagnose?{query}", content=body)
    assert r.status_code == status and words in r.json()["detail"]


def test_upload_above_the_limit_is_refused(settings, registry) -> None:
    small = settings.model_copy(update={"max_upload_bytes": 1000})
    with TestClient(create_app(small, registry), raise_server_exceptions=False) as c:
        r = c.post("/ui/api/diagnose?robot=iiwa7&name=rec.csv", content=b"0" * 5000)
        assert r.status_code == 413 and r.json()["error"] == "upload_too_large"


@pytest.mark.parametrize("body", [{"robot": "nosuch"}, {"robot": "iiwa7", "duration_s": 0.1},
                                  {"robot": "iiwa7", "duration_s": "ten"}])
def test_twin_arguments_are_checked(client: TestClient, body: dict) -> None:
    assert client.post("/ui/api/twin", json=body).status_code == 422


def test_unreadable_recording_ends_the_job_with_the_reason(client: TestClient) -> None:
    r = client.post("/ui/api/diagnose?robot=iiwa7&name=broken.csv", content=b"not,a,recording\n1,2,3\n")
    assert r.status_code == 201
    job = _wait_job(client, r.json()["id"])
    assert job["state"] == "error" and job["detail"]
    # its files are not served: only what a finished job wrote, never the uploaded recording
    assert client.get(f"/ui/jobs/{job['id']}/recording.csv").status_code == 404
    assert client.get(f"/ui/jobs/{job['id']}/report.html").status_code == 404
    assert client.get("/ui/api/jobs/x99").status_code == 404


def test_a_twin_view_sends_only_new_samples_and_at_most_the_newest(tmp_path) -> None:
    from service.api.console_jobs import Job

    job = Job("t1", "twin", {"robot": "iiwa7"}, tmp_path)
    for k in range(1000):
        job.samples.append((k, {"t": k / 25.0}))
    job.n_samples = 1000
    first = job.view(since=-1, limit=300)["samples"]
    assert [s["i"] for s in first] == list(range(700, 1000))  # a page that fell behind gets the last 12 s
    assert [s["i"] for s in job.view(since=995)["samples"]] == [996, 997, 998, 999]
    assert job.view(since=999)["samples"] == []


def test_old_finished_jobs_are_forgotten_with_their_files(tmp_path) -> None:
    from service.api.console_jobs import ConsoleJobs, UnknownJob

    jobs = ConsoleJobs(tmp_path, keep_finished=2)
    made = []
    for _ in range(4):
        job = jobs._new("diagnose", {})
        (job.out_dir / "report.html").write_text("<html></html>")
        job.state = "done"
        made.append(job)
    running = jobs._new("diagnose", {})  # the fifth: the oldest two finished ones go
    assert [j.id for j in jobs.list()] == [made[2].id, made[3].id, running.id]
    assert not made[0].out_dir.exists() and made[3].out_dir.exists()
    with pytest.raises(UnknownJob):
        jobs.get(made[0].id)
