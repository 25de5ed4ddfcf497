# make demo : set up, then palpate the breast model in the browser
# make test : set up, then run every test (Rust and Python)
.PHONY: setup test test-rust test-python demo bench validate screenshots clean

setup:
	bash scripts/setup.sh

test: setup test-rust test-python

test-rust:
	cargo test --release -p volspring

test-python:
	.venv/bin/python -m pytest -q tests

demo: setup
	.venv/bin/volspring demo

bench: setup
	cargo bench -p volspring
	.venv/bin/volspring bench

validate: setup
	.venv/bin/volspring validate --out docs/validation

# refresh the committed docs/screenshot.png (tests write theirs under out/test-artifacts/)
screenshots: setup
	VOLSPRING_SCREENSHOT_DIR=docs .venv/bin/python -m pytest -q tests/test_browser.py

clean:
	rm -rf target .venv web/node_modules
