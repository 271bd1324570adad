"""The demo video's caption: the last control step sent, and when."""

from forecaster.demo.report import control_caption

STEPS = [
    {"t_s": 3.6, "label": "set_action sittingdown", "ok": True},
    {"t_s": 5.4, "label": "override right_arm -> phoning", "ok": False},
]


def test_caption_names_the_last_step_sent_and_its_time():
    assert control_caption(STEPS, 1.0) == "no control yet"
    assert control_caption(STEPS, 4.0) == "set_action sittingdown at 3.6 s"
    assert control_caption(STEPS, 9.0) == "override right_arm -> phoning at 5.4 s (FAILED)"
