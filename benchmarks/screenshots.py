"""Screenshots of `robot-embed view` in a real browser: headless Chromium (Debian's
package) driven by Playwright with its ``executable_path`` (Playwright's own browser
download is not needed). The viewer's browser test takes its pictures with
:func:`screenshot`; run as a script, it writes the docs' images of each view.

    python benchmarks/screenshots.py --out docs/images     # view_robot/design/data.png
"""

from __future__ import annotations

import argparse
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

#: Flags for a headless Chromium on a machine with no network and no GPU (WebGL in
#: software).
CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def chromium() -> str | None:
    """The Chromium executable, or ``None`` where it is not installed."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Page:
    """One open page of the viewer: :meth:`snap` screenshots it as it is now (the page
    stays connected, so a change made through the viewer's API shows without a reload)."""

    def __init__(self, page: object) -> None:
        self.page = page

    def snap(self, path: Path, wait_ms: int = 700) -> bytes:
        """Let the scene draw for ``wait_ms``, then write a PNG to ``path``."""
        page: Any = self.page
        page.wait_for_timeout(wait_ms)
        return page.screenshot(path=str(path))


@contextmanager
def browser(size: tuple[int, int] = (1100, 700)) -> Iterator[Callable[[str], Page]]:
    """Headless Chromium for a while: yields ``open(url)``, a :class:`Page` of ``url`` once
    its scene's canvas is there (the software-GL notice closed)."""
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    executable = chromium()
    if executable is None:
        raise RuntimeError("no chromium on PATH (Debian: apt-get install chromium)")
    with sync_playwright() as playwright:
        chrome = playwright.chromium.launch(
            executable_path=executable, headless=True, args=list(CHROMIUM_FLAGS)
        )

        def open_page(url: str) -> Page:
            page = chrome.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(url, wait_until="domcontentloaded")
            page.wait_for_selector("canvas", timeout=30_000)
            close = page.locator(".mantine-Notification-closeButton")  # software-GL notice
            if close.count():  # best effort: a notice still sliding in is left alone
                with suppress(PlaywrightError):
                    close.first.click(timeout=2_000, force=True)
            return Page(page)

        try:
            yield open_page
        finally:
            chrome.close()


def main() -> None:
    import tempfile

    from robot_embed.pretrained import load_shipped
    from robot_embed.robots import read_robot
    from robot_embed.view import DataViewer, DesignViewer, Viewer, robot_meshes

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--design", type=Path, help="a design folder [default: a small search]")
    parser.add_argument("--data", type=Path, help="a dataset [default: a small one]")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    robot = read_robot("kuka_iiwa/model.urdf")
    meshes = robot_meshes("kuka_iiwa/model.urdf", robot)
    viewer = Viewer(robot, load_shipped(None), port=8123, meshes=meshes)
    viewer.set_joint_positions([0.4, 0.6, 0.0, -1.2, 0.3, 0.8, 0.0])
    viewer.set_target(0, [0.45, 0.2, 0.55], [0.0, 1.0, 0.0, 0.0])
    viewer.ghost_menu.value = "sample 1"
    with browser() as open_page, tempfile.TemporaryDirectory() as folder:
        open_page(f"http://127.0.0.1:{viewer.port}").snap(args.out / "view_robot.png", 1500)
        viewer.stop()
        design, data = args.design, args.data
        if design is None or data is None:
            from robot_embed.config.data import GenerateConfig
            from robot_embed.config.design import DesignConfig
            from robot_embed.data import generate_dataset
            from robot_embed.design.report import design_for
            from robot_embed.kinematics.targets import write_random_targets

            targets = Path(folder) / "targets.csv"
            write_random_targets(robot, targets, 16, 0)
            if design is None:
                design = Path(folder) / "design"
                design_for(targets, DesignConfig(budget=300, dof=(7,)), design)
            if data is None:
                data = Path(folder) / "data"
                generate_dataset(
                    data,
                    GenerateConfig(
                        family="arm", joints=(4, 6), robots_per_joint=3, poses_per_robot=50
                    ),
                )
        for name, make in (
            ("design", lambda: DesignViewer(design, 8124)),
            ("data", lambda: DataViewer(data, 8125)),
        ):
            shown = make()
            shown.step.value = 3
            open_page(f"http://127.0.0.1:{shown.port}").snap(args.out / f"view_{name}.png", 1500)
            shown.stop()
    print(f"wrote {args.out}/view_robot.png, view_design.png, view_data.png")


if __name__ == "__main__":
    main()
