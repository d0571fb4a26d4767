"""The task registry: counts, groups, lookups, and errors that name the bad entry."""

from collections import Counter

import pytest

from mbabench.errors import MbabenchError
from mbabench.tasks import all_tasks, get_task, load_registry, select_tasks


def test_registry_has_57_tasks_with_paper_group_counts():
    tasks = all_tasks()
    assert len(tasks) == 57
    counts = Counter(t.group for t in tasks)
    assert counts == {"easy": 28, "medium": 11, "hard": 6, "very_hard": 5, "adroit": 3, "dexart": 4}
    assert Counter(t.suite for t in tasks) == {"metaworld": 50, "adroit": 3, "dexart": 4}


def test_every_task_names_its_object_and_expert():
    for t in all_tasks():
        assert t.object and t.object_note, t.id
        assert t.expert == {"metaworld": "scripted", "adroit": "vrl3", "dexart": "ppo"}[t.suite]
        assert t.num_demos == {"metaworld": 10, "adroit": 10, "dexart": 100}[t.suite]


def test_registry_matches_paper_csv_task_set():
    import csv
    from importlib.resources import files

    rows = list(csv.DictReader(files("mbabench").joinpath("data/sim_results.csv").open()))
    paper = {f"{r['suite']}/{r['task']}" for r in rows}
    assert paper == {t.id for t in all_tasks()}


def test_lookup_by_unique_name_and_ambiguity():
    assert get_task("drawer-open").id == "metaworld/drawer-open"
    with pytest.raises(MbabenchError, match="ambiguous"):
        get_task("hammer")
    with pytest.raises(MbabenchError, match="unknown task"):
        get_task("metaworld/not-a-task")


def test_filters():
    assert len(select_tasks(suite="metaworld", group="very_hard")) == 5
    assert {t.suite for t in select_tasks(suite="adroit,dexart")} == {"adroit", "dexart"}
    assert [t.id for t in select_tasks(tasks="metaworld/hammer,adroit/door")] == ["metaworld/hammer", "adroit/door"]
    with pytest.raises(MbabenchError, match="unknown suite"):
        select_tasks(suite="robosuite")
    with pytest.raises(MbabenchError, match="unknown group"):
        select_tasks(group="trivial")


@pytest.mark.parametrize(
    "row, message",
    [
        ("{id: metaworld/x, group: easy, env_id: x-v3, object: obj}", "missing field.*object_note"),
        ("{id: metaworld/x, group: impossible, env_id: x-v3, object: obj, object_note: n}", "task metaworld/x: group"),
        ("{id: metaworld/x, group: easy, env_id: x-v3, object: obj, object_note: n, colour: red}", "unknown field.*colour"),
        ("{id: nosuite, group: easy}", "suite/name"),
        # YAML would keep the second value silently
        ("{id: metaworld/x, group: easy, env_id: x-v3, object: obj, object_note: n, group: hard}",
         r"not valid YAML \(line [0-9]+, column 79: key 'group' given twice"),
    ],
)
def test_bad_entries_are_named(tmp_path, row, message):
    src = open(__import__("mbabench.tasks").tasks.registry_path()).read()
    head = src.split("\ntasks:")[0]
    p = tmp_path / "tasks.yaml"
    p.write_text(head + "\ntasks:\n  - " + row + "\n")
    with pytest.raises(MbabenchError, match=message):
        load_registry(p)


def test_the_package_ships_the_registry_it_reads_in_a_clone(monkeypatch):
    """A wheel (`pip install .`, not -e) has no repository tasks.yaml beside it: it reads the copy in
    the package data, which is a link to the repository's file, so the two cannot drift apart."""
    from pathlib import Path

    import mbabench

    from mbabench import tasks

    shipped = Path(mbabench.__file__).parent / "data" / "tasks.yaml"
    assert shipped.is_symlink() and shipped.resolve() == (Path(mbabench.__file__).parents[1] / "tasks.yaml").resolve()
    # an installed package: no repository file beside it, so registry_path falls back to the shipped copy
    real_exists = Path.exists
    monkeypatch.setattr(Path, "exists", lambda self: False if self.parent.name != "data" and self.name == "tasks.yaml"
                        else real_exists(self))
    monkeypatch.delenv("MBABENCH_TASKS", raising=False)
    assert tasks.registry_path() == shipped.parent.resolve() / "tasks.yaml"
    assert tasks.load_registry(tasks.registry_path()) == tasks.load_registry(Path(mbabench.__file__).parents[1] / "tasks.yaml")
