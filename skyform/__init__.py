"""The ``skyform`` command line (:mod:`skyform.cli`) and the show tools' front ends."""
