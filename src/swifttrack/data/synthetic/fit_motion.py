"""``python -m swifttrack.data.synthetic.fit_motion``: fit the hand-held camera motion to the
thesis's Tables 4.1 / 4.2 (:mod:`swifttrack.data.synthetic._fit`)."""

import sys

from swifttrack.data.synthetic._fit import main

if __name__ == "__main__":
    sys.exit(main())
