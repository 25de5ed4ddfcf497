# make demo : set up, then palpate the breast model in the browser
# make test : set up, then run every test (Rust, Python, and the installed wheel)
# make wheel: the wheel (viewer and three.js bundled) in out/wheels/
.PHONY: setup test test-rust test-python wheel test-wheel demo bench validate screenshots clean

setup:
	bash scripts/setup.sh

test: setup test-rust test-python test-wheel

test-rust:
	cargo test --release -p volspring

test-python:
	.venv/bin/python -m pytest -q tests

# abi3 wheel (CPython 3.9+) with the viewer and the three.js modules it imports
wheel: setup
	.venv/bin/python scripts/bundle_viewer.py
	rm -rf out/wheels
	.venv/bin/maturin build --release --strip --quiet -o out/wheels

# install the wheel into a fresh venv outside the checkout and smoke-test it
test-wheel: wheel
	bash scripts/test_wheel.sh

demo: setup
	.venv/bin/volspring demo

bench: setup
	cargo bench -p volspring
	.venv/bin/volspring bench

validate: setup
	.venv/bin/volspring validate --out docs/validation

# refresh the committed docs/screenshot.png and docs/viewer/ (tests write theirs under out/test-artifacts/)
screenshots: setup
	VOLSPRING_SCREENSHOT_DIR=docs .venv/bin/python -m pytest -q tests/test_browser.py tests/test_trainer_browser.py

clean:
	rm -rf target .venv web/node_modules out/wheels python/volspring/apps/viewer
