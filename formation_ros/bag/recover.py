"""``recover BAG``: make a killed recording a complete rosbag2 bag (see writer.recover)."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from .errors import BagError
from .writer import recover


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='recover',
        description='Rewrite a killed recording (MCAP without summary/footer) into a complete bag '
                    'that ros2 bag info/play and Foxglove open.')
    parser.add_argument('bag', help='the bag folder (or its .mcap file)')
    parser.add_argument('--no-keep', action='store_true',
                        help='delete the truncated original instead of keeping it as <name>.mcap.truncated')
    args = parser.parse_args(argv)
    try:
        res = recover(args.bag, keep_original=not args.no_keep)
    except BagError as err:
        print(f'recover: {err}', file=sys.stderr)
        return 1
    except Exception as err:  # one line, never a traceback
        print(f'recover: unexpected {type(err).__name__}: {" ".join(str(err).split())}', file=sys.stderr)
        return 1
    note = {'complete': 'already complete, nothing to do',
            'metadata': 'rebuilt metadata.yaml',
            'rewritten': 'rewrote the MCAP with summary and footer, rebuilt metadata.yaml'}[res.action]
    kept = f'; original kept as {res.kept.name}' if res.kept else ''
    print(f'{res.path}: {note} ({res.message_count} messages){kept}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
