"""A table never drops a method it is given (an unregistered one, an old results file): it gets a row."""
from lbdnn.experiments import preset
from lbdnn.experiments import two_link


def test_two_link_table_keeps_a_method_it_does_not_know():
    cfg = preset("two-link")
    text = two_link.table(cfg, {"composite": {"e_rms_deg": 0.3}, "someone-elses": {"e_rms_deg": 0.4}})
    rows = [r for r in text.splitlines() if r.startswith("| ") and not r.startswith("| Method")]
    assert [r.split(" | ")[0] for r in rows] == ["| Composite Lb-DNN (this paper)", "| someone-elses"]
    assert rows[1].split(" | ")[1:3] == ["0.400", "—"]          # the paper did not run it: no value beside ours
    assert rows[0].split(" | ")[1:3] == ["0.300", "0.308"]      # the paper's method keeps its published value

