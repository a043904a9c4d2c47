"""`ros2 run taksie_demos reindex BAG_DIR`: rebuild a bag's metadata.yaml from its storage files.

For a recording that was killed before it closed its bag (see `taksie_common.bags`): sqlite3
bags keep every committed message, MCAP bags every complete chunk. Exit code 1 with one line
naming the file and the reason when the bag cannot be recovered.
"""

import argparse
import sys

from taksie_common.bag_repair import reindex
from taksie_common.bags import BagError, open_bag


def main(args=None) -> int:
    ap = argparse.ArgumentParser(prog='reindex', description='Rebuild the metadata.yaml of '
                                 'rosbag2 bags from their storage files.')
    ap.add_argument('bags', nargs='+', metavar='BAG_DIR', help='rosbag2 directory')
    ns = ap.parse_args(sys.argv[1:] if args is None else args)
    code = 0
    for path in ns.bags:
        try:
            meta = reindex(path)
            with open_bag(path) as bag:
                counts = ', '.join(f'{t} {i.count}' for t, i in bag.topics.items())
                print(f'{meta}: {bag.message_count} messages, {bag.duration_ns / 1e9:.2f} s '
                      f'({counts})')
        except BagError as err:
            print(f'reindex: error: {err}', file=sys.stderr)
            code = 1
    return code


if __name__ == '__main__':
    sys.exit(main())
