"""The shipped shared-memory Fast DDS profile (share/ctrlz_msgs_py/config/fastdds_shm.xml):
installed and well-formed (a supervisor on it beside a trainer without it:
``tests/ros/test_transport_profile_ros.py``)."""

from pathlib import Path
import xml.etree.ElementTree as ElementTree

from ament_index_python.packages import get_package_share_directory


NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def profile() -> Path:
    return Path(get_package_share_directory('ctrlz_msgs_py')) / 'config' / 'fastdds_shm.xml'


def test_the_profile_is_installed_and_declares_one_large_shared_memory_transport():
    root = ElementTree.parse(profile()).getroot()
    transports = root.findall(f'{NS}transport_descriptors/{NS}transport_descriptor')
    assert [t.findtext(f'{NS}type') for t in transports] == ['SHM']
    # The segment holds a 16 MB checkpoint twice over: under LOCALHOST the rmw adds UDP, so a
    # checkpoint still crosses in 64 KB pieces, and they must all fit in the segment at once.
    max_message = int(transports[0].findtext(f'{NS}maxMessageSize'))
    assert max_message >= 16 * 2 ** 20
    assert int(transports[0].findtext(f'{NS}segment_size')) >= 2 * max_message
    participant = root.find(f'{NS}participant')
    assert participant.get('is_default_profile') == 'true'
    assert participant.findtext(f'{NS}rtps/{NS}useBuiltinTransports') == 'false'
    assert participant.findtext(f'{NS}rtps/{NS}userTransports/{NS}transport_id') == \
        transports[0].findtext(f'{NS}transport_id')


def test_the_benchmark_runs_the_profile_with_a_smaller_segment():
    # bench_transport --segment-size: the shipped profile with only its segment (and the
    # message limit, which may not exceed it) changed, in a temporary copy.
    from benchmarks.bench_transport import shm_profile
    assert shm_profile() == str(profile())
    copy = Path(shm_profile(524288))
    shipped, changed = (ElementTree.parse(p).getroot() for p in (profile(), copy))
    path = f'{NS}transport_descriptors/{NS}transport_descriptor/'
    assert int(changed.findtext(path + f'{NS}segment_size')) == 524288
    assert int(changed.findtext(path + f'{NS}maxMessageSize')) == 524288
    for element in (f'{NS}type', f'{NS}transport_id'):
        assert changed.findtext(path + element) == shipped.findtext(path + element)
    assert ElementTree.tostring(changed.find(f'{NS}participant')) == \
        ElementTree.tostring(shipped.find(f'{NS}participant'))
    assert int(ElementTree.parse(shm_profile(64 << 20)).getroot().findtext(
        path + f'{NS}maxMessageSize')) == 16 * 2 ** 20  # a larger segment keeps the limit



