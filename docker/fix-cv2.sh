#!/bin/sh
# Keep opencv-contrib-python-headless as the only cv2. mediapipe depends on opencv-contrib-python and robosuite on
# opencv-python; all of them install into the same cv2/ folder, so the GUI builds are removed and the headless wheel
# is reinstalled over what they left behind. Fails the build when any other OpenCV distribution remains.
set -eu
pip uninstall -y opencv-python opencv-contrib-python opencv-python-headless >/dev/null 2>&1 || true
pip install --no-deps --force-reinstall -c /opt/supermimic/docker/constraints.txt opencv-contrib-python-headless
if pip list --format=freeze | grep -i -E '^opencv-' | grep -v -i '^opencv-contrib-python-headless=='; then
    echo "fix-cv2: a second OpenCV distribution is installed" >&2
    exit 1
fi
python -c "import cv2, numpy; assert numpy.__version__.startswith('1.'), numpy.__version__; print('cv2', cv2.__version__)"
