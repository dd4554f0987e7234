"""Data package `shunjun_drake.models`: the SDFormat models, model directives and package.xml.

Nothing to import; read the files through shunjun_drake.resources.models_dir().
"""
