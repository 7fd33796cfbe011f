"""IDF reader/writer and the EnergyPlus 9.5 -> 25.2 upgrade of the Energym model."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from jbc.sims.energyplus.idf import Idf, IdfObject
from jbc.sims.energyplus.upgrade import (
    RULE_CLASSES,
    UNCHANGED_CLASSES,
    upgrade_file,
    upgrade_idf,
)

VARIANTS = ("th", "pump")

SMALL = """\
!- a header comment, with; separators, inside
  Version,9.5;

  Timestep,20;   ! free comment, not a label

  Zone,
    Z1,                      !- Name
    0,                       !- Direction of Relative North {deg}
    ,                        !- X Origin {m}
    1.5;                     !- Y Origin {m}

  HeatBalanceAlgorithm,ConductionTransferFunction,2000;  !- a label for the last field

  Output:VariableDictionary,IDF;
"""

SMALL_95_MODEL = """\
  Version,9.5;
  ScheduleTypeLimits,Temperature,-60,200,CONTINUOUS;
  InternalMass,Part,PARTITIONS,Z1,4.5;
  People,P,Z1,Sched,People,1,,,,,Act,0,No,ZoneAveraged,,Off;
  People,Q,Z1,Sched,People,1,,,,,Act,0,No,SurfaceWeighted,,Off;
  GroundHeatExchanger:System,GHE,In,Out,0.001,Model,Temps,0.7,2.3e6,RF,Array1;
  ExternalInterface,FunctionalMockupUnitExport;
  ExternalInterface:FunctionalMockupUnitExport:To:Schedule,T_sp,Temperature,T_sp_fmu,20;
  ExternalInterface:FunctionalMockupUnitExport:To:Schedule,U_sp,,U_sp_fmu,0.5;
  ExternalInterface:FunctionalMockupUnitExport:From:Variable,Z1,Zone Air Temperature,Z1_T;
  Timestep,20;
"""


# ---------------------------------------------------------------- parsing


def test_parse_fields_comments_and_layout():
    idf = Idf.parse(SMALL)
    assert [o.cls for o in idf.objects] == ["Version", "Timestep", "Zone", "HeatBalanceAlgorithm",
                                           "Output:VariableDictionary"]
    zone = idf.one("zone")
    assert zone.fields == ["Z1", "0", "", "1.5"]
    assert zone.comments == ["Name", "Direction of Relative North {deg}", "X Origin {m}", "Y Origin {m}"]
    assert idf.one("Timestep") == IdfObject("Timestep", ["20"], [""])
    hba = idf.one("HeatBalanceAlgorithm")
    assert hba.fields == ["ConductionTransferFunction", "2000"]
    assert hba.comments == ["", "a label for the last field"]
    assert idf.version == "9.5"


def test_comments_hide_separators():
    idf = Idf.parse("A, x, ! y; z,\n  w; ! tail; more\n!B, c;\n")
    assert idf.objects == [IdfObject("A", ["x", "w"], ["", ""])]


def test_object_without_fields():
    idf = Idf.parse("Lead Input;\nSimulation Data;\n")
    assert [(o.cls, o.fields) for o in idf.objects] == [("Lead Input", []), ("Simulation Data", [])]
    assert Idf.parse(idf.to_text()) == idf


@pytest.mark.parametrize(("text", "line"), [
    ("Version,9.5;\n\nTimestep,\n  20\n", 3),
    ("Version,9.5;\n  ! fine\n  dangling text  ! comment\n", 3),
    ("Version,9.5; trailing\n", 1),
    ("Version,9.5;\n\n  ;\n", 3),
    ("Version,9.5;\n  , 1, 2;\n", 2),
])
def test_malformed_input_names_the_line(text, line):
    with pytest.raises(ValueError, match=rf"^line {line}: "):
        Idf.parse(text)


def test_writer_layout():
    obj = IdfObject("Zone", ["Z1", "", "A_rather_long_value_for_the_column"], ["Name", "", "Long"])
    lines = Idf([obj]).to_text().splitlines()
    assert lines == [
        "  Zone,",
        "    Z1,                      !- Name",
        "    ,",
        "    A_rather_long_value_for_the_column;  !- Long",
    ]
    assert lines[1].index("!-") == 29


@pytest.mark.parametrize("value", ["a,b", "a;b", "a!b", "a\nb", " a"])
def test_writer_refuses_unwritable_values(value):
    with pytest.raises(ValueError, match="cannot be written"):
        Idf([IdfObject("Zone", [value])]).to_text()


def test_round_trip_small(tmp_path):
    idf = Idf.parse(SMALL)
    assert Idf.parse(idf.to_text()) == idf
    path = idf.write(tmp_path / "small.idf", header=["made by a test"])
    assert Idf.read(path) == idf
    assert path.read_text().startswith("! made by a test\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.idf"]


# ---------------------------------------------------------------- objects and queries


def test_object_get_set_insert_name():
    obj = IdfObject("Zone", ["Z1"])
    assert obj.comments == [""] and obj.name == "Z1"
    assert obj.get(3) == "" and obj.get(3, "x") == "x"
    obj.set(3, "7")
    assert obj.fields == ["Z1", "", "", "7"] and obj.comments == ["", "", "", ""]
    obj.insert(1, "", "Space Name")
    assert obj.fields == ["Z1", "", "", "", "7"] and obj.comments[1] == "Space Name"
    assert IdfObject("Version").name == ""
    with pytest.raises(ValueError, match="comments"):
        IdfObject("Zone", ["a"], ["x", "y"])


def test_find_one_remove_add():
    idf = Idf.parse(SMALL + "Zone,Z2;\nzone,z3;\n")
    assert [o.name for o in idf.objects_of("ZONE")] == ["Z1", "Z2", "z3"]
    assert idf.find("zone", "z2").name == "Z2"
    assert idf.find("Zone", "nowhere") is None
    with pytest.raises(ValueError, match=r"Zone .*found 3"):
        idf.one("Zone")
    with pytest.raises(ValueError, match=r"Foo:Bar .*found 0"):
        idf.one("Foo:Bar")

    removed = idf.remove(lambda o: o.is_a("Zone") and o.name.lower() != "z1")
    assert [o.name for o in removed] == ["Z2", "z3"]
    assert [o.name for o in idf.objects_of("Zone")] == ["Z1"]
    assert [o.cls for o in idf.remove("timestep")] == ["Timestep"]
    assert idf.objects_of("Timestep") == []

    new = idf.add(IdfObject("Timestep", ["6"]), after=idf.one("Version"))
    assert idf.objects[1] is new
    last = idf.add(IdfObject("Output:Diagnostics", ["DisplayExtraWarnings"]))
    assert idf.objects[-1] is last
    with pytest.raises(ValueError, match="not in this model"):
        idf.add(IdfObject("Zone", ["Z9"]), after=IdfObject("Zone", ["Z1"]))


# ---------------------------------------------------------------- the published models


def _published(energym_dir: Path, variant: str, v25: bool = False) -> Path:
    path = (energym_dir / "v25" / f"Apartments_heavy_{variant}_v25.idf" if v25
            else energym_dir / f"Apartments_heavy_{variant}.idf")
    if not path.exists():
        pytest.skip(f"needs {path}")
    return path


@pytest.fixture(scope="module", params=VARIANTS)
def variant(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def model_95(energym_dir, variant) -> Idf:
    return Idf.read(_published(energym_dir, variant))


@pytest.fixture(scope="module")
def model_v25(energym_dir, variant) -> Idf:
    return Idf.read(_published(energym_dir, variant, v25=True))


def test_parse_is_fast(energym_dir):
    text = _published(energym_dir, "th").read_text()
    start = time.perf_counter()
    Idf.parse(text)
    assert time.perf_counter() - start < 1.0


@pytest.mark.parametrize("which", ["9.5", "25.2"])
def test_round_trip_published(model_95, model_v25, which):
    idf = model_95 if which == "9.5" else model_v25
    again = Idf.parse(idf.to_text())
    assert len(again.objects) == len(idf.objects)
    for a, b in zip(again.objects, idf.objects, strict=True):
        assert a == b
    assert idf.version == which


def test_unchanged_classes_are_those_of_the_published_models(energym_dir):
    classes = {o.cls for v in VARIANTS for o in Idf.read(_published(energym_dir, v)).objects}
    assert classes == UNCHANGED_CLASSES | RULE_CLASSES
    assert not UNCHANGED_CLASSES & RULE_CLASSES


def _normalized(obj: IdfObject) -> tuple[str, tuple]:
    """Class (lower case) and fields: numbers as floats, text lower case, trailing blanks dropped."""
    fields = list(obj.fields)
    while fields and not fields[-1]:
        fields.pop()
    return obj.cls.lower(), tuple(_value(v) for v in fields)


def _value(text: str) -> float | str:
    try:
        return float(text)
    except ValueError:
        return text.lower()


def _entries(items: list[dict]) -> set[tuple]:
    return {tuple(sorted(d.items())) for d in items}


def test_upgrade_matches_the_shipped_v25_model(model_95, model_v25, energym_dir, variant):
    before = Idf.parse(model_95.to_text())
    upgraded, interface = upgrade_idf(model_95)
    assert model_95 == before
    assert upgraded.version == "25.2"
    assert len(upgraded.objects) == len(model_v25.objects)
    for ours, shipped in zip(upgraded.objects, model_v25.objects, strict=True):
        assert _normalized(ours) == _normalized(shipped), (ours, shipped)
    shipped_interface = json.loads(
        (energym_dir / "v25" / f"Apartments_heavy_{variant}_v25.interface.json").read_text())
    for part in ("inputs", "outputs"):
        assert _entries(interface[part]) == _entries(shipped_interface[part])


def test_upgrade_file_writes_model_and_interface(energym_dir, model_v25, variant, tmp_path):
    dst = tmp_path / f"{variant}_v25.idf"
    interface = upgrade_file(_published(energym_dir, variant), dst)
    assert [_normalized(o) for o in Idf.read(dst).objects] == [_normalized(o) for o in model_v25.objects]
    assert json.loads((tmp_path / f"{variant}_v25.interface.json").read_text()) == interface
    assert dst.read_text().startswith(f"! Upgraded from EnergyPlus 9.5 (Apartments_heavy_{variant}.idf) to 25.2")


def test_upgrade_refuses_an_unknown_class(model_95):
    idf = Idf(list(model_95.objects))
    idf.add(IdfObject("Foo:Bar", ["x"]))
    with pytest.raises(ValueError, match=r"no EnergyPlus 9\.5 -> 25\.2 rule for class Foo:Bar \(1 object\)"):
        upgrade_idf(idf)


def test_upgrade_refuses_the_upgraded_model(model_v25):
    with pytest.raises(ValueError, match=r"version '25\.2'.*expects version '9\.5'"):
        upgrade_idf(model_v25)


def test_upgrade_refuses_another_version():
    with pytest.raises(ValueError, match=r"version '9\.4'.*expects version '9\.5'"):
        upgrade_idf(Idf.parse(SMALL_95_MODEL.replace("Version,9.5;", "Version,9.4;")))


# ---------------------------------------------------------------- the rules, on a small model


def test_upgrade_rules_on_a_small_model():
    upgraded, interface = upgrade_idf(Idf.parse(SMALL_95_MODEL))
    assert upgraded.version == "25.2"
    assert upgraded.one("InternalMass").fields == ["Part", "PARTITIONS", "Z1", "", "4.5"]
    assert upgraded.find("People", "P").get(12) == "EnclosureAveraged"
    assert upgraded.find("People", "Q").get(12) == "SurfaceWeighted"
    ghe = upgraded.one("GroundHeatExchanger:System")
    assert ghe.fields[8:] == ["RF", "", "", "", "Array1"]
    assert not [o for o in upgraded.objects if o.cls.lower().startswith("externalinterface")]
    assert upgraded.find("Schedule:Constant", "T_sp").fields == ["T_sp", "Temperature", "20"]
    assert upgraded.find("Schedule:Constant", "U_sp").fields == ["U_sp", "Any Number", "0.5"]
    assert [o.name for o in upgraded.objects_of("ScheduleTypeLimits")] == ["Temperature", "Any Number"]
    assert [o.cls for o in upgraded.objects] == [
        "Version", "ScheduleTypeLimits", "ScheduleTypeLimits", "InternalMass", "People", "People",
        "GroundHeatExchanger:System", "Schedule:Constant", "Schedule:Constant", "Timestep"]
    assert interface == {
        "inputs": [{"fmu_name": "T_sp_fmu", "schedule": "T_sp", "initial": 20.0},
                   {"fmu_name": "U_sp_fmu", "schedule": "U_sp", "initial": 0.5}],
        "outputs": [{"fmu_name": "Z1_T", "key": "Z1", "variable": "Zone Air Temperature"}],
    }


def test_upgrade_type_limits_fallback_is_a_knob():
    upgraded, _ = upgrade_idf(Idf.parse(SMALL_95_MODEL), schedule_type_limits="Temperature")
    assert upgraded.find("Schedule:Constant", "U_sp").get(1) == "Temperature"
    assert len(upgraded.objects_of("ScheduleTypeLimits")) == 1


def test_upgrade_refuses_other_external_interfaces():
    text = SMALL_95_MODEL.replace("ExternalInterface,FunctionalMockupUnitExport;", "ExternalInterface,PtolemyServer;")
    with pytest.raises(ValueError, match="PtolemyServer"):
        upgrade_idf(Idf.parse(text))
