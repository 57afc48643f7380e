"""Shared test set-up: keep DVC quiet and its site cache inside the test's temp folders."""

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _dvc_environment(tmp_path_factory):
    os.environ["DVC_NO_ANALYTICS"] = "1"
    os.environ.setdefault("DVC_SITE_CACHE_DIR", str(tmp_path_factory.mktemp("dvc-site-cache")))
    yield
