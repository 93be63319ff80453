"""The table of job kinds (`mmjax.kinds`): every kind of results file has its one record, read by `load`,
`report`, `summary`, `open_results` and the CLI; a toy kind added through the table alone loads, reports and
summarizes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import mmjax
from mmjax import kinds
from mmjax.cli import HELP_SECTIONS
from mmjax.config import Config
from mmjax.domain.catalog import ChannelInfo
from mmjax.reports.document import Document, Section, Table
from mmjax.results import Result, common_fields
from mmjax.store import files
from mmjax.store.files import ResultsFileError, atomic_h5, open_results, put, read_config, write_header

TOY = "mmjax.toy"


@dataclasses.dataclass(repr=False)
class ToyResult(Result):
    """The toy file's one array."""

    values: np.ndarray | None = None

    @classmethod
    def from_data(cls, data, path, figures=(), times=None) -> ToyResult:
        return cls(**common_fields(data, path, figures), values=data.values)

    def summary(self) -> str:
        return toy_summary(self.path)


@dataclasses.dataclass
class ToyData:
    cfg: Config
    attrs: dict
    values: np.ndarray


def read_toy(path) -> ToyData:
    with open_results(path, TOY) as f:
        return ToyData(read_config(f.attrs), dict(f.attrs), f["values"][()])


def write_toy(path, values) -> Path:
    cfg = Config.of(mmjax.validate({}))
    with atomic_h5(path) as f:
        write_header(f, TOY, cfg, {"seed": 0}, ChannelInfo(["a"], ["m"], ["N"]))
        put(f, "values", np.asarray(values, float), "m", "toy values", dims=("sample",))
    return Path(path)


def toy_summary(path) -> str:
    return f"toy: sum {read_toy(path).values.sum():g} m"


def toy_document(path, out_dir) -> Document:
    data = read_toy(path)
    table = Table(["i", "value [m]"], [[str(i), f"{v:g}"] for i, v in enumerate(data.values)])
    (Path(out_dir) / "toy.md").write_text(table.markdown())
    return Document(
        "Toy",
        TOY,
        Path(path),
        [("samples", str(len(data.values)))],
        None,
        [Section("values", tables=[table])],
        {},
        [Path(out_dir) / "toy.md"],
    )


@pytest.fixture
def toy_kind():
    record = kinds.register(
        kinds.JobKind("toy", TOY, "toy.h5", ToyResult, read_toy, toy_document, toy_summary, write=write_toy)
    )
    yield record
    kinds.KINDS.pop(TOY)
    files.KINDS.remove(TOY)


def test_a_toy_kind_added_through_the_table_loads_reports_and_summarizes(tmp_path, toy_kind):
    path = write_toy(tmp_path / "toy.h5", [1.0, 2.5, 4.0])
    result = mmjax.load(path)
    assert type(result) is ToyResult and result.values.tolist() == [1.0, 2.5, 4.0]
    assert list(result.channels.names) == ["a"] and result.config == Config.of(mmjax.validate({}))
    assert kinds.summary(path) == "toy: sum 7.5 m" == result.summary()
    written = mmjax.report(path, tmp_path / "rep", formats="html,md")
    assert {p.name for p in written} == {"toy.md", "report.html"}
    assert "| 2 | 4 |" in (tmp_path / "rep" / "toy.md").read_text()
    assert "Toy" in (tmp_path / "rep" / "report.html").read_text()


def test_a_kind_not_in_the_table_is_refused_naming_the_file(tmp_path):
    path = tmp_path / "toy.h5"
    with atomic_h5(path) as f:
        write_header(f, TOY, Config.of(mmjax.validate({})), {}, ChannelInfo(["a"], ["m"], ["N"]))
    with pytest.raises(ResultsFileError, match=rf"{path}: not an mmjax results file"):
        mmjax.load(path)


def test_every_kind_has_one_record_that_the_store_and_the_cli_read():
    assert files.KINDS == list(kinds.KINDS)  # what open_results accepts is the table
    assert [r.kind for r in kinds.TABLE] == [f"mmjax.{r.name}" for r in kinds.TABLE]
    for r in kinds.TABLE:
        assert HELP_SECTIONS[r.name] == r.sections and issubclass(r.result, Result)
        assert r.run is not None and r.write is not None and r.file == f"{r.name}.h5"
        assert kinds.job(r.name) is r
    with pytest.raises(KeyError, match="no job kind 'nope'"):
        kinds.job("nope")
