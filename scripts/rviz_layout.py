#!/usr/bin/python3
"""Prints the QMainWindow State of rviz/bayes_stereo.rviz: the "Overview" image panel docked on
the left, LEFT px wide, in a WIDTH x HEIGHT window (the rest is the 3D view). rviz restores docks
by object name, which is the panel's (the Image display's) name. Needs python3-pyqt5 (a
developer tool; nothing at run time needs it).
    scripts/rviz_layout.py [WIDTH HEIGHT LEFT]   (default 1600 900 960)
"""
import os
import sys

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
from PyQt5.QtCore import Qt  # noqa: E402
from PyQt5.QtWidgets import QApplication, QDockWidget, QMainWindow, QToolBar, QWidget  # noqa: E402

width, height, left = (int(a) for a in (sys.argv[1:4] if len(sys.argv) > 3 else (1600, 900, 960)))
app = QApplication(sys.argv[:1])
window = QMainWindow()
window.setCentralWidget(QWidget())
dock = QDockWidget("Overview")
dock.setObjectName("Overview")
dock.setWidget(QWidget())
window.addDockWidget(Qt.LeftDockWidgetArea, dock)
tools = QToolBar("Tools")
tools.setObjectName("Tools")
window.addToolBar(Qt.TopToolBarArea, tools)
window.resize(width, height)
window.show()
app.processEvents()
window.resizeDocks([dock], [left], Qt.Horizontal)
app.processEvents()
print(bytes(window.saveState().toHex()).decode())
