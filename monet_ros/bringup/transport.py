"""Fast DDS transport for large frames.

Fast DDS transport for large frames: a shared-memory profile when the stack's camera frames
would not fit Fast DDS's default segment (``large_frame_transport``).
"""
import os
import pathlib

from monet_ros.bringup.params import config_dir


# Fast DDS carries a sample between processes of one host in shared memory only when it fits
# the writer's segment, 512 KiB by default (Fast DDS 2.x, Jazzy's rmw_fastrtps); a larger one
# goes over UDP in 64 KiB fragments, and a best-effort subscriber (the monet node's camera,
# nodes/qos.py SENSOR) loses every frame one fragment of which overflows the socket buffer: of a
# D435i's 1280x720 rgb8 frames (2.6 MiB) monet received 1 in 15 on this machine's loopback.
SHM_SEGMENT_BYTES = 512 * 1024
SHM_PROFILE = 'fastdds_shm.xml'            # config/: 4 MiB segments
DDS_PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def large_frame_transport(frame_bytes, cfg_dir=None, env=None):
    """For camera frames of ``frame_bytes``: ({environment variable: value}, note or None).

    Frames too large for Fast DDS's default shared-memory segment get config/fastdds_shm.xml
    (SHM_SEGMENT_BYTES), unless the user chose a DDS profile or another RMW (a warning).
    """
    env = os.environ if env is None else env
    # The sample holds the frame and the message's own fields (header, encoding, sizes).
    if not frame_bytes or frame_bytes + 4096 <= SHM_SEGMENT_BYTES:
        return {}, None
    size = f'{frame_bytes / 2**20:.1f} MiB'
    rmw = env.get('RMW_IMPLEMENTATION', '').strip()
    chosen = [var for var in DDS_PROFILE_VARS if env.get(var, '').strip()]
    if chosen or rmw not in ('', 'rmw_fastrtps_cpp'):
        what = f'{chosen[0]} is set' if chosen else f'RMW_IMPLEMENTATION={rmw}'
        return {}, (f"warning: camera frames of {size} exceed Fast DDS's default 512 KiB "
                    f'shared-memory segment and {what}: a best-effort subscriber loses most '
                    f'of them over UDP unless the transport carries them whole (config/'
                    f'{SHM_PROFILE})')
    profile = (pathlib.Path(cfg_dir) if cfg_dir else config_dir()) / SHM_PROFILE
    if not profile.is_file():
        return {}, f'warning: camera frames of {size}: no {profile} to carry them whole'
    return ({DDS_PROFILE_VARS[0]: str(profile)},
            f"camera frames of {size} exceed Fast DDS's default 512 KiB shared-memory segment: "
            f'the nodes run with {DDS_PROFILE_VARS[0]}={profile} (4 MiB segments)')
