from taksie_sim_bridge.contact import markdown, press


def test_pressing_deeper_into_the_desk_presses_harder():
    result = press([0, 1, 2])
    shallow, _, deep = result['rows']
    assert deep['force_mean_n'] > shallow['force_mean_n'] > 0
    assert deep['tcp_below_contact_mm'] > shallow['tcp_below_contact_mm']
    assert markdown(result).count('\n') == 5
