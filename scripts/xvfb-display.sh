# Sourced by the dashboard measurement scripts: where DISPLAY is unset, start Xvfb :99
# (1280x800, 24 bit) for the rest of the script and stop it when the script exits.
if [ -z "${DISPLAY:-}" ]; then
    Xvfb :99 -screen 0 1280x800x24 >/dev/null 2>&1 &
    xvfb=$!
    trap 'kill $xvfb 2>/dev/null || true' EXIT
    export DISPLAY=:99
    sleep 2
fi
