# nemo_cpp, the Python module (a binding of the public API, nets/nemo.hpp): a package folder
# build/python/nemo_cpp/ (__init__.py + the _core extension), importable with
# PYTHONPATH=build/python; `cmake --install build --component python` puts it where
# Debian's python3 looks (NEMO_PYTHON_INSTALL_DIR, README "Python").
# The extension's sources, by concern (module.cpp says which is which).
pybind11_add_module(nemo_cpp_core MODULE module.cpp errors.cpp log.cpp arrays.cpp values.cpp nemos.cpp
                    model.cpp geometry.cpp files.cpp)
target_link_libraries(nemo_cpp_core PRIVATE nemo)
set(NEMO_PYTHON_PACKAGE_DIR ${CMAKE_BINARY_DIR}/python/nemo_cpp)
set_target_properties(nemo_cpp_core PROPERTIES OUTPUT_NAME _core
                      LIBRARY_OUTPUT_DIRECTORY ${NEMO_PYTHON_PACKAGE_DIR})
# __init__.py, and model.py / utils.py: nemolib.model's and nemolib.utils' names.
set(NEMO_PYTHON_SOURCES nemo_cpp/__init__.py nemo_cpp/model.py nemo_cpp/utils.py)
foreach(f ${NEMO_PYTHON_SOURCES})
  configure_file(${f} ${CMAKE_BINARY_DIR}/python/${f} COPYONLY)
endforeach()
# The converter's safe unpickler, for load_nemo of an official NeMO.pt.
set(NEMO_SAFE_PICKLE ${PROJECT_SOURCE_DIR}/weights/safe_pickle.py)
configure_file(${NEMO_SAFE_PICKLE} ${NEMO_PYTHON_PACKAGE_DIR}/_safe_pickle.py COPYONLY)

execute_process(COMMAND ${PYTHON_EXECUTABLE} -c "import sysconfig; print(sysconfig.get_path('platlib'))"
                OUTPUT_VARIABLE NEMO_PYTHON_PLATLIB OUTPUT_STRIP_TRAILING_WHITESPACE)
set(NEMO_PYTHON_INSTALL_DIR ${NEMO_PYTHON_PLATLIB} CACHE PATH
    "Where `cmake --install --component python` puts the nemo_cpp package")
install(TARGETS nemo_cpp_core LIBRARY DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
        COMPONENT python EXCLUDE_FROM_ALL)
install(FILES ${NEMO_PYTHON_SOURCES} DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
        COMPONENT python EXCLUDE_FROM_ALL)
install(FILES ${NEMO_SAFE_PICKLE} DESTINATION ${NEMO_PYTHON_INSTALL_DIR}/nemo_cpp
        RENAME _safe_pickle.py COMPONENT python EXCLUDE_FROM_ALL)
